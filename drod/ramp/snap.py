"""The damped motion of a snap, computed for the recording only (never in the solver's path).

A jump of a ramp is a pair of equilibria (the last state before the fold, the landing state); the
motion between them is animated by the DER's damped pseudo-dynamics at the landing load
(:mod:`drod.der.dynamics`, the same leapfrog as the explicit relaxations), from the fold-side state
nudged along its softest mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drod.der import dynamics
from drod.der import model as dm
from drod.quantities import check_int, check_real

__all__ = ["SnapParams", "SnapMotion", "snap_motion"]


@dataclass(frozen=True)
class SnapParams:
    """Numerics of the damped pseudo-dynamics that animates a snap (validated).

    The motion is M phi'' = -grad E(phi) - c M phi' at the landing load, leapfrog with the
    relaxation's own fictitious masses M (Gershgorin bounds, drod.der.model.RodModel.gershgorin),
    from the fold-side state to the landing state. It is pseudo-time, not physical time: the masses
    are chosen for the stability of the explicit step, not the rod's inertia.
    """

    # Frames kept per snap: enough for a smooth playback at 30 frames/s for two seconds.
    frames: int = 60
    # Damping ratio of the landing state's slowest mode: 0.5 is underdamped (the coil overshoots
    # and rings a little, ~16 % per swing) yet settles within ~2 periods.
    damping_ratio: float = 0.5
    # Displacement (rad, max norm) of the start along the fold-side state's softest mode. The
    # ramp stops within fold_tol (1e-6) of the fold, where the state creeps away at a rate
    # ~ sqrt(alpha - alpha_fold): ~40000 steps for n = 2, N = 50, before the snap (a few hundred
    # steps) starts. 0.1 rad, 3 % of a coil's unwinding (~3 rad), starts it within ~2000 steps.
    nudge: float = 0.1
    # Fraction of the leapfrog's stability bound dt < 2 (as the relaxation's dt_factor).
    dt_factor: float = 0.9
    # The motion has settled when every angle is within this distance (rad) of the landing state
    # and moves less than settle_tol / 10 per step: a thousandth of a coil, invisible in a frame.
    settle_tol: float = 1e-3
    # Step cap in units of N: the settling time scales like 1/sqrt(lowest eigenvalue) ~ N; the
    # n = 2, N = 50 snaps settle in ~45 N steps; 2000 N bounds a pathological case (~2 s at N = 50).
    max_steps_per_segment: int = 2000

    def __post_init__(self):
        check_int("frames", self.frames, low=2, prefix="snap ")
        for name in ("damping_ratio", "nudge", "settle_tol"):
            check_real(name, getattr(self, name), low=0.0, prefix="snap ")
        check_real("dt_factor", self.dt_factor, low=0.0, high=1.0, prefix="snap ")  # < 1: stability
        check_int("max_steps_per_segment", self.max_steps_per_segment, prefix="snap ")


@dataclass(frozen=True, eq=False)
class SnapMotion:
    """A snap as a sequence of shapes: ``phi`` (F, N) edge angles [rad], ``pseudo_time`` (F,)
    (leapfrog time, arbitrary units), ``tip_angle`` (F,) [rad]. Frames are spaced evenly in the
    change of shape (cumulative max-norm change of phi), so the fast unwinding gets as many frames
    as the slow start and the ringing; the first frame is the fold-side state, the last the landing
    state. ``settled`` is False when the dynamics did not reach the landing state within the step
    cap (the last frame is still the landing state); ``steps`` counts leapfrog steps."""

    phi: np.ndarray
    pseudo_time: np.ndarray
    tip_angle: np.ndarray
    settled: bool
    steps: int


def snap_motion(n: float, jump, *, params: SnapParams | None = None) -> SnapMotion:
    """The damped motion of ``jump`` (a :class:`drod.ramp.engine.Jump` whose records carry
    ``phi``) at its landing load: from the fold-side state ``jump.before.phi`` nudged along its
    softest mode to the landing state ``jump.after.phi``; see :class:`SnapParams`."""
    p = params if params is not None else SnapParams()
    b, a = np.asarray(jump.before.phi, float), np.asarray(jump.after.phi, float)
    if b.shape != a.shape or b.ndim != 1:
        raise ValueError("the jump's records must carry edge angles phi of one shape (N,)")
    N = b.size
    alpha = float(jump.after.alpha)
    model = dm.RodModel(n, N)
    mass = model.gershgorin(alpha)
    inv_mass = 1.0 / mass
    lam = dynamics.scaled_min_eigenvalue(model, a, alpha, mass)  # slowest mode of M^-1 H
    c = 2.0 * p.damping_ratio * math.sqrt(max(lam, 0.0))
    dt = 2.0 * p.dt_factor
    keep, kick = dynamics.drag_factors(c, dt)  # semi-implicit drag, as the viscous relaxation's
    mode = dynamics.softest_mode(model, b, alpha, a - b)
    if float(mode @ (a - b)) < 0:
        mode = -mode
    phi, v = b + p.nudge * mode, np.zeros(N)
    # keep a state whenever it has moved visibly (1/10 of a frame's share of a coil) since the last
    kept, times, step = [b.copy(), phi.copy()], [0.0, 0.0], 0
    thr = 0.1 * float(np.max(np.abs(a - b))) / p.frames
    settled = False
    for step in range(1, p.max_steps_per_segment * N + 1):
        phi, v = dynamics.leapfrog_step(model, phi, v, alpha, inv_mass, keep, kick, dt)
        if np.max(np.abs(phi - kept[-1])) > thr:
            kept.append(phi.copy())
            times.append(step * dt)
        if step % 10 == 0 and np.max(np.abs(phi - a)) < p.settle_tol and np.max(np.abs(dt * v)) < 0.1 * p.settle_tol:
            settled = True
            break
    kept.append(a.copy())
    times.append(step * dt)
    K = np.asarray(kept)
    arc = np.concatenate(([0.0], np.cumsum(np.max(np.abs(np.diff(K, axis=0)), axis=1))))
    idx = np.searchsorted(arc, np.linspace(0.0, arc[-1], p.frames), side="left")
    idx = np.clip(idx, 0, len(K) - 1)
    idx[0], idx[-1] = 0, len(K) - 1
    frames = K[idx]
    tips = np.array([dm.observables(model, f, alpha)["tip_angle"] for f in frames])
    return SnapMotion(phi=frames, pseudo_time=np.asarray(times)[idx], tip_angle=tips, settled=settled, steps=step)
