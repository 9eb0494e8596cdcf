"""Quasi-static load ramps of the discrete elastic rod: the one ramp engine.

A ramp follows the stable equilibria as alpha is raised and lowered along a path of waypoints,
detects the jumps at folds, localises them and certifies them. :func:`run_ramp` is the engine;
:func:`relax_from_rest` is the same engine on the path (0, alpha) when its one-launch path
(:func:`drod.der.follow_batch`) cannot reach alpha. The engine knows the DER only through
:func:`drod.der.relax` (a warm-started relaxation that also returns the end state's branch
tangent, Hessian inertia and lowest eigenvalue); it writes nothing itself: files, rerun and
progress bars are observers (:mod:`drod.ramp.output`, :mod:`drod.ramp.observers`).

Each load step is four named steps (the methods of :class:`_Engine`):

* **predict**: from the last accepted equilibrium (phi_k at alpha_k) to alpha_k + d along the
  branch tangent, phi_pred = phi_k + d dphi/dalpha, dphi/dalpha = -H^-1 dg/dalpha (computed in the
  kernel at the end of phi_k's relaxation); d is capped so that no edge angle is predicted to move
  more than ``max_predictor`` (near a fold the tangent diverges like (alpha_f - alpha)^(-1/2)).
* **classify**: relax from phi_pred and compare: the relaxed state is the *continuation* of phi_k
  when it stays within ``continuity_tol`` of the prediction in curvature (max over nodes of the
  change of the discrete curvature, 1/L). A failed relaxation (diverged, not converged, stalled)
  ends the ramp; a converged but unstable one (a saddle, which Newton can reach) is refused.
* **localise**: a deviating step is halved and retried from phi_k. On a smooth piece of branch the
  deviation from a tangent predictor falls like d^2, so halving ends in an accepted step; across a
  fold the relaxed state has snapped to another branch and the deviation tends to the finite size
  of the snap however small d becomes. Halving stops at the localisation width fold_tol * alpha
  (never below a few ulps of alpha): the fold is then bracketed by [alpha_k, alpha_k + d].
* **certify**: the landing state relaxed back at alpha_k must *not* return to phi_k
  (reversibility: a snapped state stays on the branch it landed on, which coexists with phi_k's at
  alpha_k). A landing state that returns is continuation after all (just below a fold the branch
  bends like sqrt(alpha_f - alpha), so a coarse fold_tol can make a genuine continuation step
  deviate). A certification relaxation that fails ends the ramp: it never certifies a jump.

The curvature norm is chosen because the coexisting states of the tightest fold pairs differ most
in curvature (n = 2: < 0.1 in the clamp curvature, while their edge angles differ by < 1e-3 rad).
Stability is the kernel's: every LDL^T pivot of the Hessian > 0 (drod.der.tridiag.inertia).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Protocol, Sequence

import numpy as np

from drod.der import FromRestResult, RelaxParams, relax, relax_on_rest_branch
from drod.der import model as dm
from drod.quantities import check_alpha, check_int, check_n, check_real, check_segments
from drod.status import check_status

__all__ = ["check_path", "RampParams", "RampState", "Record", "Jump", "RampResult", "RampObserver", "run_ramp", "relax_from_rest",
           "RECORD_KEYS", "DEFAULT_ALPHA_STEP"]


def check_path(path) -> tuple[float, ...]:
    """A load path: >= 2 finite alpha waypoints >= 0, starting at 0, no piece of zero length.
    Returns it as floats; ValueError names what is wrong (the one check of a path: scenarios
    prefix their file and key)."""
    try:
        path = tuple(float(a) for a in path)
    except (TypeError, ValueError):
        raise ValueError(f"must be a sequence of numbers, got {path!r}") from None
    if len(path) < 2:
        raise ValueError(f"needs at least two alpha waypoints, got {list(path)!r}")
    if not all(math.isfinite(a) for a in path):
        raise ValueError(f"must hold finite alphas, got {list(path)!r}")
    if path[0] != 0.0:
        raise ValueError(f"must start at 0 (the rest shape is the only state known without a ramp), got {path[0]!r}")
    if any(a < 0 for a in path):
        raise ValueError(f"holds a negative alpha (gravity cannot pull upwards here): {list(path)!r}")
    if any(a == b for a, b in zip(path, path[1:])):
        raise ValueError(f"repeats a waypoint (a piece of zero length): {list(path)!r}")
    return path


@dataclass(frozen=True)
class RampParams:
    """Numerics of a load ramp (validated on construction).

    path: alpha waypoints, ramped in straight pieces; path[0] must be 0 (the rest shape).
    step: largest alpha increment between accepted equilibria.
    fold_tol: relative width of the alpha bracket a jump is localised to (floored at a few ulps of
        alpha: a bracket cannot be narrower than float64 can tell apart).
    continuity_tol: max curvature deviation (1/L) of a relaxed state from its tangent prediction
        for the step to count as continuation. 0.02 is ~1/5 of the smallest snap seen on the n = 2
        and n = 3 branches (the clamp curvature of n = 2's tight fold pair differs by < 0.1), and
        well above the relaxation's noise in curvature (tol / h ~ 1e-7 at N = 100).
    max_predictor: largest change of any edge angle the tangent predictor may propose in one step
        (rad); near a fold the tangent diverges like (alpha_f - alpha)^(-1/2), and this caps the
        step there. 0.25 rad keeps the predictor inside its linear regime.
    growth: factor by which the step grows again after each accepted step (2: undo one halving).
    max_relaxations: the ramp stops ("failed", saying so) after this many relaxations. A ramp
        needs about (path length / step) + 60 per fold (bisection to 1e-6 and certification); the
        default 10^6 only bites on a runaway (a path of 10^9 in steps of 1).
    """

    path: tuple[float, ...]
    step: float
    fold_tol: float = 1e-6
    continuity_tol: float = 0.02
    max_predictor: float = 0.25
    growth: float = 2.0
    max_relaxations: int = 1_000_000

    def __post_init__(self):
        try:
            object.__setattr__(self, "path", check_path(self.path))
        except ValueError as exc:
            raise ValueError(f"load path {exc}") from None
        for name in ("step", "fold_tol", "continuity_tol", "max_predictor"):
            check_real(name, getattr(self, name), low=0.0, prefix="ramp ")
        check_real("growth", self.growth, low=1.0, low_open=False, prefix="ramp ")
        check_int("max_relaxations", self.max_relaxations, prefix="ramp ")

    @property
    def alpha_max(self) -> float:
        return max(self.path)


# observables written for every accepted equilibrium (equilibria.csv columns, in order)
RECORD_KEYS = (
    "index", "alpha", "direction", "clamp_curvature", "tip_angle", "tip_x", "tip_y", "energy",
    "residual", "iterations", "status", "stable", "min_eigenvalue", "hamiltonian_spread", "wall_s",
)


@dataclass(frozen=True, eq=False)
class Record:
    """One accepted equilibrium of a ramp (a row of equilibria.csv, plus its shape).

    Lengths in L, angles in rad, curvature in 1/L, energy in K/L; ``index`` counts accepted
    equilibria from 0 (the rest shape); ``direction`` "up" | "down" is the leg's loading sense;
    ``phi`` (N,) edge angles and ``nodes`` (N+1, 2) node positions (None for a record read back from
    a file)."""

    index: int
    alpha: float
    direction: str
    clamp_curvature: float
    tip_angle: float
    tip_x: float
    tip_y: float
    energy: float
    residual: float
    iterations: int
    status: str
    stable: bool
    min_eigenvalue: float
    hamiltonian_spread: float
    wall_s: float
    phi: np.ndarray | None = field(default=None, repr=False)
    nodes: np.ndarray | None = field(default=None, repr=False)

    def row(self) -> dict:
        """The scalars, keyed as the columns of equilibria.csv (RECORD_KEYS)."""
        return {k: getattr(self, k) for k in RECORD_KEYS}

    @classmethod
    def from_row(cls, row: dict) -> "Record":
        """A record from :meth:`row` (JSON round trip; no shape)."""
        return cls(**{k: row[k] for k in RECORD_KEYS})


@dataclass(frozen=True, eq=False)
class Jump:
    """A snap: the ramp left its branch between ``bracket`` = (lower, upper alpha), the last
    accepted load before the jump and the load of the landing state (in either order of
    loading). ``alpha`` is the bracket's midpoint, the localised fold; ``before`` is the last
    equilibrium before the jump and ``after`` the landing equilibrium; ``deviation`` the landing
    state's curvature deviation from the tangent prediction (1/L)."""

    direction: str  # "up" | "down"
    alpha: float
    bracket: tuple[float, float]
    before: Record
    after: Record
    deviation: float

    def to_dict(self) -> dict:
        """The jumps.json form: before/after as their scalar rows."""
        return {
            "direction": self.direction,
            "alpha": self.alpha,
            "bracket": list(self.bracket),
            "deviation": self.deviation,
            "before": self.before.row(),
            "after": self.after.row(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Jump":
        return cls(direction=d["direction"], alpha=float(d["alpha"]), bracket=tuple(d["bracket"]),
                   before=Record.from_row(d["before"]), after=Record.from_row(d["after"]),
                   deviation=float(d["deviation"]))


@dataclass
class RampState:
    """Where a ramp is: enough to resume it exactly (see :mod:`drod.ramp.output`)."""

    leg: int  # index of the path piece being ramped: path[leg] -> path[leg + 1]
    alpha: float
    phi: np.ndarray  # edge angles of the last accepted equilibrium, shape (N,), rad
    step: float  # the step to try next
    n_records: int  # accepted equilibria so far
    last_record: Record | None = None  # the last accepted equilibrium
    jumps: list[Jump] = field(default_factory=list)
    # branch tangent dphi/dalpha at phi (N,); not checkpointed (recomputed on resume)
    tangent: np.ndarray | None = field(default=None, repr=False)
    # counters since the start of the ramp, resumes included (checkpointed with the state)
    relaxations: int = 0
    iterations: int = 0
    rejected_unstable: int = 0


@dataclass
class RampResult:
    """A ramp's outcome: ``status`` (drod.status.RAMP) "completed" (``success``) or "failed",
    ``message`` one sentence saying where and why."""

    status: str  # "completed" | "failed"
    message: str
    records: list[Record]
    jumps: list[Jump]
    wall_s: float  # solver wall time of this run (relaxations and stepping), s
    relaxations: int  # relaxations run, accepted or not
    iterations: int  # relaxation iterations in all
    state: RampState | None = None
    rejected_unstable: int = 0  # converged relaxations refused because they were unstable
    last_result: object = field(default=None, repr=False)  # RelaxResult of the last accepted equilibrium
    failed_result: object = field(default=None, repr=False)  # RelaxResult of the relaxation that failed

    def __post_init__(self):
        check_status("ramp", self.status)

    @property
    def success(self) -> bool:
        return self.status == "completed"


class RampObserver(Protocol):
    """What a ramp reports to: every accepted equilibrium (its record carries the shape), every
    jump. Observers write, draw or print; they never change the ramp."""

    def on_equilibrium(self, record: Record, state: RampState) -> None: ...
    def on_jump(self, jump: Jump, state: RampState) -> None: ...


class _RampFailed(Exception):
    """Ends a ramp: a relaxation failed, an unstable state was refused at the localisation width,
    or the relaxation budget ran out. Carries the one-line reason."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


class _Engine:
    """The steps of one ramp (see the module docstring); counts every relaxation it runs."""

    def __init__(self, n, segments, params: RampParams, relax_params: RelaxParams):
        self.n, self.segments = float(n), int(segments)
        self.rod = dm.RodModel(n, segments)
        self.p, self.rp = params, relax_params
        self.relaxations = self.iterations = self.rejected_unstable = 0
        self.last_result = None  # the RelaxResult of the last accepted equilibrium

    def relax(self, alpha: float, phi0: np.ndarray):
        if self.relaxations >= self.p.max_relaxations:
            raise _RampFailed(f"stopped after max_relaxations = {self.p.max_relaxations} relaxations at "
                              f"alpha = {alpha:.6g}: raise [load] step or the budget")
        res = relax(self.n, alpha, self.segments, phi0=phi0, params=self.rp, allow_coarse=True)
        self.relaxations += 1
        self.iterations += int(res.iterations)
        return res

    def localisation_width(self, alpha: float) -> float:
        # fold_tol relative, but never below 8 ulps of alpha: halving cannot go further in float64
        return max(self.p.fold_tol * max(abs(alpha), 1.0), 8.0 * math.ulp(max(abs(alpha), 1.0)))

    def curvature_deviation(self, a: np.ndarray, b: np.ndarray) -> float:
        return float(np.max(np.abs(dm.curvature(self.rod, a) - dm.curvature(self.rod, b))))

    def predict(self, state: "RampState", end: float, loc_width: float) -> tuple[float, float, np.ndarray]:
        """(target alpha, step d, predicted phi) towards the leg's end ``end``."""
        sign = 1.0 if end > state.alpha else -1.0
        tan = state.tangent
        if tan is None or not np.all(np.isfinite(tan)):
            tan = np.zeros_like(state.phi)  # singular Hessian: fall back to a zeroth-order predictor
        remaining = abs(end - state.alpha)
        d = min(state.step, remaining)
        tan_max = float(np.max(np.abs(tan)))
        if tan_max * d > self.p.max_predictor:
            d = max(self.p.max_predictor / tan_max, min(loc_width, remaining))
        target = end if d >= remaining else state.alpha + sign * d
        # d itself, not |target - alpha|: that can exceed d by an ulp of alpha, and a step capped at
        # the localisation width must compare equal to it, or the halving below never ends (it
        # looped 10^6 times at n = 8, N = 50, alpha = 1525.77)
        return target, (remaining if target == end else d), state.phi + (target - state.alpha) * tan

    def classify(self, res, phi_pred: np.ndarray, target: float, state: "RampState") -> tuple[str, float]:
        """("continuation" | "deviates" | "unstable", curvature deviation); raises on a failure."""
        if res.status == "diverged":
            raise _RampFailed(f"relaxation diverged at alpha = {target:.6g} (from alpha = {state.alpha:.6g}); "
                              "try a smaller time step (relax dt factor)", res)
        if not res.converged:
            # No retry with a smaller step: a warm-started relaxation needs ~N steps far from a fold
            # and a few times more next to one, far below the default cap; hitting the cap means the
            # cap is too low for this rod, and smaller load steps would only crawl.
            hint = ("Newton need not converge past a fold: use a damped method such as 'preconditioned'"
                    if self.rp.method == "newton" else "raise relax.max_iterations")
            raise _RampFailed(f"relaxation did not converge at alpha = {target:.6g} ({res.status}) within "
                              f"{res.iterations} iterations (residual {res.residual:.3g}); {hint}", res)
        if not res.stable:
            # A converged but unstable equilibrium (a Newton-type method can find saddles): a
            # quasi-statically loaded filament is never there, so it is never accepted.
            self.rejected_unstable += 1
            return "unstable", math.nan
        dev = self.curvature_deviation(res.phi, phi_pred)
        return ("continuation" if dev <= self.p.continuity_tol else "deviates"), dev

    def certify(self, res, state: "RampState") -> bool:
        """True if the landing state ``res`` is a jump: relaxed back at the previous load it does not
        return to the previous equilibrium. A failed certification relaxation raises."""
        back = self.relax(state.alpha, res.phi)
        if not back.converged:
            raise _RampFailed(f"the certification relaxation back at alpha = {state.alpha:.6g} failed "
                              f"({back.status}: {back.message}); the candidate jump at alpha = {res.alpha:.6g} "
                              "is not certified", back)
        return self.curvature_deviation(back.phi, state.phi) > self.p.continuity_tol

    def record(self, res, direction: str, index: int) -> "Record":
        return Record(
            index=index, alpha=float(res.alpha), direction=direction,
            clamp_curvature=float(res.clamp_curvature), tip_angle=float(res.tip_angle),
            tip_x=float(res.tip_x), tip_y=float(res.tip_y), energy=float(res.energy),
            residual=float(res.residual), iterations=int(res.iterations), status=res.status,
            stable=bool(res.stable), min_eigenvalue=float(res.min_eigenvalue),
            hamiltonian_spread=float(res.hamiltonian_spread), wall_s=float(res.wall_s),
            phi=np.array(res.phi), nodes=np.array(res.nodes),
        )


def _direction(path, leg: int) -> str:
    return "up" if path[min(leg, len(path) - 2) + 1] > path[min(leg, len(path) - 2)] else "down"


def run_ramp(
    n: float,
    segments: int,
    params: RampParams,
    *,
    relax_params: RelaxParams | None = None,
    observers: Sequence[RampObserver] = (),
    resume: RampState | None = None,
    allow_coarse: bool = False,
) -> RampResult:
    """Ramp alpha along ``params.path`` for the rod (n, segments), starting from the rest shape
    (or from ``resume``). Returns a :class:`RampResult`; never raises on a numerical failure (a
    relaxation that diverges or does not converge ends the ramp with status "failed"). A rod too
    coarse for n and the path's largest alpha is refused (ValueError) unless ``allow_coarse``."""
    if not isinstance(params, RampParams):
        raise ValueError(f"params must be a RampParams, got {type(params).__name__}")
    relax_params = relax_params if relax_params is not None else RelaxParams()
    if not allow_coarse:
        dm.check_resolution(check_n(n), check_segments(segments), params.alpha_max)
    eng = _Engine(n, segments, params, relax_params)
    path = params.path
    t0 = time.perf_counter()
    records: list[Record] = []
    base = (0, 0, 0) if resume is None else (resume.relaxations, resume.iterations, resume.rejected_unstable)

    def count(st: "RampState") -> None:
        st.relaxations, st.iterations, st.rejected_unstable = (
            base[0] + eng.relaxations, base[1] + eng.iterations, base[2] + eng.rejected_unstable)

    def emit(rec: Record, st: "RampState") -> None:
        count(st)
        records.append(rec)
        for ob in observers:
            ob.on_equilibrium(rec, st)

    def result(status: str, message: str, st, failed=None) -> RampResult:
        if st is not None:
            count(st)
        return RampResult(status, message, records, [] if st is None else st.jumps, time.perf_counter() - t0,
                          eng.relaxations, eng.iterations, st, eng.rejected_unstable, eng.last_result, failed)

    if resume is None:
        res = eng.relax(0.0, dm.rest_angles(eng.rod))
        if not res.converged:
            return result("failed", f"the rest shape did not relax at alpha = 0 ({res.status})", None, res)
        eng.last_result = res
        rec = eng.record(res, _direction(path, 0), 0)
        state = RampState(leg=0, alpha=0.0, phi=np.array(res.phi), step=params.step, n_records=1, last_record=rec,
                          tangent=res.tangent)
        emit(rec, state)
    else:
        state = replace(resume, phi=np.array(resume.phi), jumps=list(resume.jumps))
        if state.tangent is None:
            # the kernel's tangent at the checkpointed equilibrium, as the uninterrupted ramp had it:
            # relaxing a converged state returns it unmoved (0 steps) with rod_finish's tangent of the
            # same phi, so the resumed predictor is bit-identical (the numpy twin, drod.der.model.tangent,
            # agrees only to rounding). Not counted: the uninterrupted ramp ran no such relaxation.
            back = relax(eng.n, state.alpha, eng.segments, phi0=state.phi, params=relax_params, allow_coarse=True)
            if back.converged and np.array_equal(back.phi, state.phi):
                state.tangent = back.tangent
            else:
                state.tangent = dm.tangent(eng.rod, state.phi, state.alpha)

    try:
        while state.leg < len(path) - 1:
            end = path[state.leg + 1]
            direction = _direction(path, state.leg)
            if (end - state.alpha) * (1.0 if direction == "up" else -1.0) <= 0.0:
                state.leg += 1
                continue
            loc_width = eng.localisation_width(state.alpha)
            target, d, phi_pred = eng.predict(state, end, loc_width)
            res = eng.relax(target, phi_pred)
            verdict, deviation = eng.classify(res, phi_pred, target, state)
            if verdict == "unstable":
                if d > loc_width:
                    state.step = d / 2.0
                    continue
                raise _RampFailed(f"the relaxation converged to an UNSTABLE equilibrium at alpha = {target:.6g} "
                                  f"(method {relax_params.method!r}); not accepted - use a damped method such as "
                                  "'preconditioned'", res)
            jump = None
            if verdict == "deviates":
                if d > loc_width:  # localise: bisection towards the fold
                    state.step = d / 2.0
                    continue
                if eng.certify(res, state):
                    before = state.last_record
                    rec = eng.record(res, direction, state.n_records)
                    jump = Jump(direction=direction, alpha=0.5 * (state.alpha + float(target)),
                                bracket=(min(state.alpha, float(target)), max(state.alpha, float(target))),
                                before=before, after=rec, deviation=deviation)
            rec = jump.after if jump is not None else eng.record(res, direction, state.n_records)
            step = params.step if verdict == "deviates" else min(params.step, d * params.growth)
            eng.last_result = res
            state = RampState(state.leg, float(target), np.array(res.phi), step, state.n_records + 1, rec,
                              state.jumps + ([jump] if jump is not None else []), tangent=res.tangent)
            if jump is not None:
                count(state)
                for ob in observers:
                    ob.on_jump(jump, state)
            emit(rec, state)
    except _RampFailed as exc:
        return result("failed", str(exc), state, exc.result)
    return result("completed", "ramp completed", state)


# Largest load increment of relax_from_rest's fallback ramp. A ramp increment costs about as many
# steps as a relaxation from the rest shape (the count depends only logarithmically on the start
# error), so few, large increments are cheapest; the engine's predictor cap and continuity test
# shrink it where the branch turns.
DEFAULT_ALPHA_STEP = 50.0
# relax_from_rest only needs to know that a snap happened, not where to 1e-6: 1e-3 relative keeps the
# bisection short (~10 halvings) while the bracket still names the fold to three digits.
FROM_REST_FOLD_TOL = 1e-3
# relax_from_rest's one-launch half, its result type and its continuity test live with the
# single-equilibrium API in drod.der (drod/der/from_rest.py); the ramp below is the other half.


def relax_from_rest(n, alpha, segments, *, params: RelaxParams | None = None, alpha_step=None,
                    observers: Sequence[RampObserver] = (), allow_coarse: bool = False) -> FromRestResult:
    """The equilibrium at ``alpha`` on the branch connected to the rest shape (alpha = 0).

    First, one launch (:func:`drod.der.relax_on_rest_branch`): for the tridiagonal methods
    ("preconditioned", "newton") the branch followed from the rest shape to alpha inside the kernel,
    every load step checked by the corrected trapezoid rule to the ramps' continuity_tol in
    curvature, then relaxed at alpha by the method; for the explicit methods K samples of (0, alpha]
    relaxed in one launch and checked to be one smooth stable branch
    (:func:`drod.der.one_smooth_branch`). Otherwise (a fold ahead or near, a snap, a sample on
    another piece) the ramp engine runs on the path (0, alpha) with steps of at most
    ``alpha_step`` (default :data:`DEFAULT_ALPHA_STEP`).

    Returns a :class:`drod.der.FromRestResult` (statuses drod.status.FROM_REST) wrapping the
    :class:`drod.der.RelaxResult` it ends on, with ``iterations`` and ``wall_s`` summed over all
    relaxations (the followed path's Newton steps included). "converged" (``success``) is the
    answer. If the ramp snapped (alpha lies past a fold of that branch) the state is an
    equilibrium of *another* branch: status "snapped", the message naming the fold's bracket. A
    ramp that stopped before alpha gives "failed" when its last state is a converged one (at a
    lower load, or an unstable state: never the answer), else the failed relaxation's own status
    ("diverged", "max_iterations", "stalled"), the reason in the message. ``observers`` (the ramps'
    protocol) see the equilibria and jumps of the ramp, when it runs (not the one-launch path)."""
    for ob in observers:
        if not (callable(getattr(ob, "on_equilibrium", None)) and callable(getattr(ob, "on_jump", None))):
            raise ValueError(f"observers must have on_equilibrium and on_jump methods, got {ob!r}")
    alpha = check_alpha(alpha)
    step = check_real("alpha_step", DEFAULT_ALPHA_STEP if alpha_step is None else alpha_step, low=0.0)
    t0 = time.perf_counter()
    first = relax_on_rest_branch(n, alpha, segments, params=params, allow_coarse=allow_coarse)
    if first.status != "not_reached":
        return first
    return _from_rest_ramp(check_n(n), alpha, check_segments(segments), params if params is not None else RelaxParams(),
                           step, observers, first.iterations, t0)


def _from_rest_ramp(n, alpha, segments, params, step, observers, spent: int, t0: float) -> FromRestResult:
    """relax_from_rest's ramp on (0, alpha): ``spent`` steps already used, started at ``t0``. The
    ramp's relaxations are wrapped, never edited."""
    ramp = run_ramp(n, segments, RampParams(path=(0.0, alpha), step=float(step), fold_tol=FROM_REST_FOLD_TOL),
                    relax_params=params, allow_coarse=True, observers=observers)
    iterations = ramp.iterations + spent
    if ramp.success:
        res = ramp.last_result
        if ramp.jumps:
            j = ramp.jumps[0]
            status = "snapped"
            msg = (f"SNAPPED: no equilibrium on the rest-shape branch at alpha = {alpha:g}; it snapped at a fold "
                   f"in [{j.bracket[0]:.6g}, {j.bracket[1]:.6g}] ({len(ramp.jumps)} snap(s)), and this is an "
                   f"equilibrium of another branch; ramp of {len(ramp.records)} equilibria, "
                   f"{ramp.relaxations} relaxations, {ramp.iterations} steps")
        else:
            status = "converged"
            msg = (f"converged: ramp of {len(ramp.records)} equilibria ({ramp.relaxations} relaxations), "
                   f"{ramp.iterations} steps in all")
        return FromRestResult(status, msg, res, iterations, time.perf_counter() - t0)
    res = ramp.failed_result
    if res is None:
        # stopped with no failed relaxation to show (the relaxation budget): the last accepted
        # equilibrium, at a lower load, flagged as not the answer
        res = ramp.last_result
        return FromRestResult("failed", f"ramp stopped at alpha = {res.alpha:.6g} before {alpha:g}: {ramp.message}",
                              res, iterations, time.perf_counter() - t0)
    if res.converged:
        # a relaxation that converged and still ended the ramp (an unstable state refused at the
        # localisation width): an equilibrium, but a saddle and at an intermediate load - not the answer
        return FromRestResult("failed", f"{res.message} at alpha = {res.alpha:.6g}, not the equilibrium asked for at "
                              f"alpha = {alpha:g} (ramp stopped: {ramp.message})", res, iterations,
                              time.perf_counter() - t0)
    return FromRestResult(res.status, f"{res.message} (ramp stopped: {ramp.message})", res, iterations,
                          time.perf_counter() - t0)
