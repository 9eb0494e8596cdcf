"""The reference check of a load ramp: its jumps against the continuum branch's folds, the
jumps an ideal ramp makes on that branch, the reference range a ramp needs, and Richardson
extrapolation of the fold loads from ramps at N and 2N.

Everything ``drod ramp`` reports about the reference lives here, so that a caller of the Python
API gets the same checks as the command (which only prints and writes their results):

    reference_branch_for(path, n)          the reference branch covering a load path
    compare_jumps(jumps, folds, n=, branch=)  each jump against a distinct fold, and its landing
                                           state against the reference state of the same shape
    expected_jumps / predict_jumps(path, branch)  the jumps an ideal ramp makes on the branch
    reference_check(path, branch, jumps)   found against predicted: a ReferenceCheck
    richardson_params / richardson_ramp / richardson  the N -> infinity extrapolation
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

__all__ = [
    "compare_jumps", "expected_jumps", "predict_jumps", "ExpectedJump", "ReferenceCheck", "reference_check",
    "reference_branch_for", "REFERENCE_MARGIN", "landing_match", "FOLD_MATCH_TOL",
    "richardson", "richardson_params", "richardson_ramp", "RichardsonResult", "RICHARDSON_LOCALISATION",
]

# The reference branch of a ramp is followed to REFERENCE_MARGIN * max(path): 2 % past the largest
# load, so that a fold at (or, at the DER's O(1/N^2) error, just beyond) the end of the path is
# still located by the continuation, which stops once alpha leaves [0, alpha_max].
REFERENCE_MARGIN = 1.02

# A jump is paired with a reference fold only if their loads agree to this relative tolerance.
# The DER's fold alpha has a relative error ~0.7 n^2 / N^2 (tests/test_ramp.py), i.e. <= 0.05
# down to N = 4n, well below the resolution rule N >= 10n; a fold further away than that is not
# the one the jump belongs to, and the jump is reported unmatched rather than paired with it.
FOLD_MATCH_TOL = 0.05

# With Richardson extrapolation the bisection width enters the extrapolated fold amplified by
# (2^p + 1)/(2^p - 1) = 5/3 (p = 2, two independent brackets); localising RICHARDSON_LOCALISATION
# times finer (both ramps) keeps it an order below the extrapolation's own error.
RICHARDSON_LOCALISATION = 0.1


def reference_branch_for(path: Sequence[float], n: float, *, margin: float = REFERENCE_MARGIN, params=None):
    """The reference branch (drod.reference.compute_branch) that covers the load ``path``: followed
    from the rest shape to ``margin * max(path)`` (see :data:`REFERENCE_MARGIN`)."""
    from drod.reference import compute_branch

    if not (margin >= 1.0 and math.isfinite(margin)):
        raise ValueError(f"reference margin must be a finite number >= 1, got {margin!r}")
    top = max(float(a) for a in path)
    if not (top > 0 and math.isfinite(top)):
        raise ValueError(f"load path must reach a finite alpha > 0, got {list(path)!r}")
    return compute_branch(n, alpha_max=margin * top, params=params)


# ---------------------------------------------------------------------------------------------
# landing states: matched by shape


def _as_dict(jump) -> dict:
    return jump.to_dict() if hasattr(jump, "to_dict") else dict(jump)


def _landing_phi(jump) -> np.ndarray | None:
    after = getattr(jump, "after", None)
    phi = getattr(after, "phi", None)
    return None if phi is None else np.asarray(phi, dtype=float)


def landing_match(branch, alpha: float, *, phi: np.ndarray | None = None, tip_angle: float | None = None,
                  tol: float | None = None):
    """The reference state a DER state at load ``alpha`` sits on (:func:`drod.reference.match_state`,
    the one matching rule: max-norm of the edge angles ``phi`` (N,) against theta at the edge
    midpoints, or the tip angle without them). Returns (piece, solution, distance) or None if no
    stable state exists at alpha or, with ``tol`` (rad), none lies within it."""
    from drod.reference import match_state

    if phi is None and tip_angle is None:
        raise ValueError("landing_match needs the edge angles phi or the tip angle")
    return match_state(branch, alpha, edge_angles=phi, tip_angle=tip_angle, tol=tol)


def _pair_folds(dirs_alphas: list[tuple[str, float]], folds, match_tol: float) -> list[Any]:
    """Pair each jump with a distinct reference fold of its kind. Within a run of consecutive
    jumps of one direction every fold is crossed at most once (leaving piece k upwards, the rod
    can return to k's upper fold only after a down-jump) and the loads are monotone (up-jumps
    rise, down-jumps fall); so the folds of a run are distinct and taken in order along it: each
    jump gets the nearest unused fold beyond the previous one's, within ``match_tol`` (relative).
    A fold whose locator failed (``located`` False: its alpha is only bracketed) is never paired:
    a jump near it is reported unmatched, not measured against an inexact load.
    Returns the fold (or None: unmatched) for each jump."""
    out: list[Any] = []
    used: set[int] = set()
    prev_dir, prev_alpha = None, None
    for direction, alpha in dirs_alphas:
        if direction != prev_dir:
            used, prev_alpha = set(), None
        kind = "upper" if direction == "up" else "lower"
        sign = 1.0 if direction == "up" else -1.0
        cands = [
            (i, f) for i, f in enumerate(folds)
            if f.kind == kind and i not in used and getattr(f, "located", True)
            and abs(alpha - f.alpha) <= match_tol * abs(f.alpha)
            and (prev_alpha is None or sign * (f.alpha - prev_alpha) > 0)
        ]
        if cands:
            i, f = min(cands, key=lambda c: abs(c[1].alpha - alpha))
            used.add(i)
            prev_alpha = f.alpha
            out.append(f)
        else:
            out.append(None)
        prev_dir = direction
    return out


def compare_jumps(jumps: Sequence[Any], folds: Sequence[Any], *, n: float, branch=None,
                  match_tol: float = FOLD_MATCH_TOL) -> list[dict]:
    """Hold each jump against the reference. Returns new dicts (the jumps.json form) with:

    - the fold: each jump is paired with a distinct reference fold of its kind (an up-ramp jumps
      at an "upper" fold, a down-ramp at a "lower" one), see :func:`_pair_folds`:
      ``reference_alpha``, ``reference_kind``, ``alpha_error`` (signed), ``relative_error``
      (|alpha - reference_alpha| / reference_alpha), ``reference_matched`` (False: no fold of its
      kind within ``match_tol``; the reference keys are then None);
    - the landing state against the reference state of the same shape at the landing alpha
      (:func:`landing_match`; needs ``branch``, else computed for the landing alpha):
      ``landing_piece`` (index of the stable piece it landed on; None when even the nearest stable
      reference state is farther than drod.reference.STATE_MATCH_TOL), ``landing_shape_error`` (the
      shape distance, rad), ``landing_clamp_curvature_error`` (1/L), ``landing_tip_error`` (L),
      ``landing_reference``.

    ``jumps`` are :class:`drod.ramp.engine.Jump` (their landing shape ``after.phi`` is used when
    present) or their dict form (then the tip angle is)."""
    from drod.reference import STATE_MATCH_TOL

    if not (match_tol > 0 and math.isfinite(match_tol)):
        raise ValueError(f"match_tol must be a finite number > 0, got {match_tol!r}")
    dicts = [_as_dict(j) for j in jumps]
    paired = _pair_folds([(d["direction"], float(d["alpha"])) for d in dicts], list(folds), match_tol)
    out = []
    for jump, j, f in zip(jumps, dicts, paired):
        kind = "upper" if j["direction"] == "up" else "lower"
        j["reference_kind"] = kind
        j["reference_matched"] = f is not None
        if f is not None:
            j["reference_alpha"] = float(f.alpha)
            j["alpha_error"] = float(j["alpha"] - f.alpha)
            j["relative_error"] = float(abs(j["alpha"] - f.alpha) / abs(f.alpha))
        else:
            j["reference_alpha"] = j["alpha_error"] = j["relative_error"] = None
        land = j["after"]
        br = branch
        if br is None:
            from drod.reference import compute_branch, default_alpha_max

            br = compute_branch(n, alpha_max=max(1.25 * land["alpha"], default_alpha_max(n), 1.0))
        m = landing_match(br, float(land["alpha"]), phi=_landing_phi(jump), tip_angle=float(land["tip_angle"]))
        if m is not None:
            piece, s, dist = m
            # held to the matching threshold: a landing state farther than STATE_MATCH_TOL from every
            # stable reference state landed on none of them (landing_piece None; the error is kept)
            j["landing_piece"] = int(piece.index) if dist <= STATE_MATCH_TOL else None
            j["landing_shape_error"] = float(dist)
            j["landing_reference"] = {
                "alpha": float(land["alpha"]),
                "piece": int(piece.index),
                "clamp_curvature": float(s.clamp_curvature),
                "tip_x": float(s.tip_x),
                "tip_y": float(s.tip_y),
                "tip_angle": float(s.tip_angle),
            }
            j["landing_clamp_curvature_error"] = float(abs(land["clamp_curvature"] - s.clamp_curvature))
            j["landing_tip_error"] = float(math.hypot(land["tip_x"] - s.tip_x, land["tip_y"] - s.tip_y))
        else:
            j["landing_piece"] = j["landing_shape_error"] = j["landing_reference"] = None
            j["landing_clamp_curvature_error"] = j["landing_tip_error"] = None
        out.append(j)
    return out


# ---------------------------------------------------------------------------------------------
# the jumps an ideal ramp makes


@dataclass(frozen=True)
class ExpectedJump:
    """A jump an ideal quasi-static ramp makes: ``direction`` "up" | "down", at the fold load
    ``alpha``, from stable piece ``from_piece`` to ``to_piece`` (None: no stable state is known
    there on the computed branch)."""

    direction: str
    alpha: float
    from_piece: int
    to_piece: int | None
    located: bool = True  # the fold it is predicted at was located (else its alpha is only bracketed)

    def to_dict(self) -> dict:
        return {"direction": self.direction, "reference_alpha": self.alpha,
                "from_piece": self.from_piece, "to_piece": self.to_piece}


@dataclass(frozen=True)
class _Piece:  # the part of a StablePiece expected_jumps needs (also built from bare folds)
    index: int
    alpha_min: float
    alpha_max: float
    lower: float | None  # lower fold alpha (None: the piece starts at the rest shape / no fold)
    upper: float | None  # upper fold alpha (None: the piece runs to the end of the branch)
    lower_located: bool = True  # the bounding folds' locator flags
    upper_located: bool = True


def _located(fold) -> bool:
    return fold is None or bool(getattr(fold, "located", True))


def _pieces(branch_or_folds) -> list[_Piece]:
    if hasattr(branch_or_folds, "stable_pieces"):
        return [
            _Piece(p.index, p.alpha_min, p.alpha_max,
                   None if p.lower_fold is None else float(p.lower_fold.alpha),
                   None if p.upper_fold is None else float(p.upper_fold.alpha),
                   _located(p.lower_fold), _located(p.upper_fold))
            for p in branch_or_folds.stable_pieces
        ]
    # Bare folds (no stability along the branch): drod.reference.fold_pieces' rule
    from drod.reference import fold_pieces

    out = []
    for k, lo, up in fold_pieces(list(branch_or_folds)):
        a_lo = None if lo is None else float(lo.alpha)
        a_up = None if up is None else float(up.alpha)
        out.append(_Piece(k, 0.0 if a_lo is None else a_lo, math.inf if a_up is None else a_up, a_lo, a_up,
                          _located(lo), _located(up)))
    return out


def _landing(pieces: list[_Piece], left: int, alpha: float, direction: str, hint: int | None) -> int | None:
    """Where a rod leaving piece ``left`` at the fold load ``alpha`` lands: ``hint`` (the piece
    the observed landing state matched) if that piece holds alpha, else the next piece in the
    numbering (up) or the previous one (down) that holds alpha."""
    holds = [p.index for p in pieces if p.index != left and p.alpha_min <= alpha <= p.alpha_max]
    if hint is not None and hint in holds:
        return hint
    if direction == "up":
        later = [k for k in holds if k > left]
        return min(later) if later else (min(holds) if holds else None)
    earlier = [k for k in holds if k < left]
    return max(earlier) if earlier else (max(holds) if holds else None)


def predict_jumps(path: Sequence[float], branch_or_folds, *, landing_pieces: Sequence[int | None] | None = None
                  ) -> list[ExpectedJump]:
    """The jumps an ideal quasi-static ramp along ``path`` makes on the reference branch.

    Based on the branch's stable pieces (``Branch.stable_pieces``; bare folds are accepted too,
    see :func:`_pieces`): the filament starts on piece 0 at alpha = 0; piece k is followed from
    its lower fold to its upper fold. Ramping up past the upper fold ending its piece, it snaps
    (to the next piece in the numbering that holds the fold load, unless ``landing_pieces[i]``,
    the piece the i-th observed jump landed on, says otherwise and holds that load); ramping down
    past the lower fold starting its piece, it snaps back. A piece ending without a fold (at the
    end of the computed branch) is left by no jump. Used to check that a DER ramp has not stepped
    over a fold or found one that is not there."""
    pieces = _pieces(branch_or_folds)
    by_index = {p.index: p for p in pieces}
    hints = list(landing_pieces or [])
    cur = by_index.get(0)
    out: list[ExpectedJump] = []
    if cur is None:
        return out
    for a, b in zip(path, path[1:]):
        a, b = float(a), float(b)
        while cur is not None:
            if b > a and cur.upper is not None and a <= cur.upper < b:
                direction, at, located = "up", cur.upper, cur.upper_located
            elif b < a and cur.lower is not None and b < cur.lower <= a:
                direction, at, located = "down", cur.lower, cur.lower_located
            else:
                break
            hint = hints[len(out)] if len(out) < len(hints) else None
            to = _landing(pieces, cur.index, at, direction, hint)
            out.append(ExpectedJump(direction, at, cur.index, to, located))
            cur = by_index.get(to) if to is not None else None
            a = at
    return out


def expected_jumps(path: Sequence[float], branch_or_folds) -> list[tuple[str, float]]:
    """:func:`predict_jumps` as [(direction, fold alpha), ...] in order."""
    return [(e.direction, e.alpha) for e in predict_jumps(path, branch_or_folds)]


@dataclass(frozen=True)
class ReferenceCheck:
    """The jumps of a ramp against those the reference branch predicts for its load path.

    ``expected``: the predicted jumps (landings guided by the observed landing pieces, see
    :func:`predict_jumps`); ``found``: the ramp's jump directions in order; ``consistent``: same
    count, directions and order, every jump paired with a distinct fold and no predicted jump
    missed, every predicted one at a located fold; ``unmatched``: indices of jumps with no
    (located) reference fold of their kind nearby; ``landing_mismatch``: indices of jumps whose
    landing piece differs from the predicted one, or whose landing state lies farther than
    drod.reference.STATE_MATCH_TOL from every stable reference state; ``unlocated``: indices of
    predicted jumps at folds the reference could only bracket (in to_dict only when there are any).
    ``success`` / ``status`` (drod.status.REFERENCE_CHECK) say ``consistent``."""

    expected: list[ExpectedJump]
    found: list[str]
    consistent: bool
    unmatched: list[int] = field(default_factory=list)
    landing_mismatch: list[int] = field(default_factory=list)
    unlocated: list[int] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.consistent

    @property
    def status(self) -> str:
        return "consistent" if self.consistent else "inconsistent"

    def to_dict(self) -> dict:
        d = {"expected": [e.to_dict() for e in self.expected], "found": list(self.found),
             "consistent": self.consistent, "unmatched": list(self.unmatched),
             "landing_mismatch": list(self.landing_mismatch)}
        if self.unlocated:
            d["unlocated"] = list(self.unlocated)
        return d

    def message(self) -> str:
        """One line saying what is wrong ('' when consistent)."""
        if self.consistent:
            return ""
        exp = [e.direction for e in self.expected]
        parts = []
        if exp != self.found:
            parts.append(
                f"the ramp found jumps {self.found} where the reference predicts {exp} at alpha "
                f"{[round(e.alpha, 4) for e in self.expected]}: a fold was skipped or spurious"
            )
        if self.unmatched:
            parts.append(f"jumps {self.unmatched} match no reference fold of their kind")
        if self.landing_mismatch:
            parts.append(f"jumps {self.landing_mismatch} landed on another stable piece than predicted, or on none")
        if self.unlocated:
            parts.append(f"predicted jumps {self.unlocated} lie at folds the reference only bracketed (not located)")
        return ("; ".join(parts) + "; reduce [load] step or [detect] continuity_tol, or raise [rod] segments")


def reference_check(path: Sequence[float], branch, jumps: Sequence[Any]) -> ReferenceCheck:
    """Hold a ramp's ``jumps`` (compared ones, from :func:`compare_jumps`, or Jump objects, which are
    compared here first: folds and landing states, not only directions) against the jumps the
    reference ``branch`` predicts for ``path``."""
    dicts = [_as_dict(j) for j in jumps]
    if hasattr(branch, "folds") and any("reference_matched" not in d for d in dicts):
        dicts = compare_jumps(jumps, branch.folds, n=branch.n, branch=branch)
    hints = [d.get("landing_piece") for d in dicts]
    exp = predict_jumps(path, branch, landing_pieces=hints)
    found = [d["direction"] for d in dicts]
    unmatched = [i for i, d in enumerate(dicts) if d.get("reference_matched") is False]
    mismatch = [i for i, (d, e) in enumerate(zip(dicts, exp))
                if (d.get("landing_piece") is not None and e.to_piece is not None and d["landing_piece"] != e.to_piece)
                or (d.get("landing_piece") is None and d.get("landing_shape_error") is not None)]
    unlocated = [i for i, e in enumerate(exp) if not e.located]
    consistent = [e.direction for e in exp] == found and not unmatched and not mismatch and not unlocated
    return ReferenceCheck(exp, found, consistent, unmatched, mismatch, unlocated)


# ---------------------------------------------------------------------------------------------
# Richardson extrapolation


def richardson(jumps: list[dict], jumps_fine: list[dict], *, order: float = 2.0) -> list[dict]:
    """Extrapolate each fold alpha to N -> infinity from ramps at N (``jumps``) and 2N
    (``jumps_fine``): alpha_R = (2^p alpha_2N - alpha_N) / (2^p - 1), p = ``order`` (the DER is
    second order, tests/test_relax.py). The two ramps must have jumped the same way (same count
    and directions, in order); otherwise ValueError, since pairing folds would be a guess.
    Returns copies of ``jumps`` with ``alpha_fine`` and ``richardson_alpha`` added, and
    ``richardson_relative_error`` where a ``reference_alpha`` is known."""
    jumps = [_as_dict(j) for j in jumps]
    jumps_fine = [_as_dict(j) for j in jumps_fine]
    if [j["direction"] for j in jumps] != [j["direction"] for j in jumps_fine]:
        raise ValueError(
            "Richardson extrapolation needs the same jumps at N and 2N; got "
            f"{[j['direction'] for j in jumps]} and {[j['direction'] for j in jumps_fine]}"
        )
    w = 2.0**order
    out = []
    for j, jf in zip(jumps, jumps_fine):
        j = dict(j)
        j["alpha_fine"] = float(jf["alpha"])
        j["richardson_alpha"] = float((w * jf["alpha"] - j["alpha"]) / (w - 1.0))
        if j.get("reference_alpha"):
            j["richardson_relative_error"] = abs(j["richardson_alpha"] - j["reference_alpha"]) / abs(j["reference_alpha"])
        out.append(j)
    return out


def richardson_params(params, *, localisation: float = RICHARDSON_LOCALISATION):
    """The ramp parameters both ramps of a Richardson extrapolation use: ``params`` with
    fold_tol multiplied by ``localisation`` (see :data:`RICHARDSON_LOCALISATION`)."""
    if not (0 < localisation <= 1):
        raise ValueError(f"Richardson localisation factor must lie in (0, 1], got {localisation!r}")
    return dataclasses.replace(params, fold_tol=params.fold_tol * localisation)


@dataclass
class RichardsonResult:
    """Richardson extrapolation of a ramp's folds: ``status`` "completed" | "failed" (the ramp at
    2N failed, or the two ramps jumped differently: ``message`` says which); ``jumps``: the
    coarse jumps with ``alpha_fine`` and ``richardson_alpha`` added (empty when failed);
    ``fine``: the ramp at 2N; ``segments_fine`` = 2N; ``wall_s``: its solver wall time (s)."""

    status: str
    message: str
    jumps: list[dict]
    fine: Any
    segments_fine: int
    wall_s: float

    @property
    def success(self) -> bool:
        return self.status == "completed"

    def to_dict(self) -> dict:
        return {"status": self.status, "message": self.message, "segments_fine": self.segments_fine,
                "wall_s": self.wall_s, "jumps_fine": [_as_dict(j) for j in (self.fine.jumps if self.fine else [])]}


def richardson_ramp(n: float, segments: int, params, jumps: Sequence[Any], *, relax_params=None,
                    order: float = 2.0, allow_coarse: bool = False) -> RichardsonResult:
    """Ramp the rod again at 2 * ``segments`` with the same ``params`` and extrapolate the folds
    of ``jumps`` (the ramp at ``segments``; Jump objects or compared dicts) with
    :func:`richardson`. ``params`` should be the ones the coarse ramp used, made with
    :func:`richardson_params` (both ramps localised finer); ``allow_coarse`` as for run_ramp. Never
    raises on a numerical failure."""
    from drod.ramp.engine import run_ramp

    t = time.perf_counter()
    fine = run_ramp(n, 2 * segments, params, relax_params=relax_params, allow_coarse=allow_coarse)
    wall = fine.wall_s if fine.wall_s else time.perf_counter() - t
    if not fine.success:
        return RichardsonResult("failed", f"the ramp at 2N = {2 * segments} for Richardson extrapolation failed: {fine.message}",
                                [], fine, 2 * segments, wall)
    try:
        out = richardson(list(jumps), list(fine.jumps), order=order)
    except ValueError as exc:
        return RichardsonResult("failed", str(exc), [], fine, 2 * segments, wall)
    return RichardsonResult("completed", "extrapolated", out, fine, 2 * segments, wall)
