"""The reference check of a load ramp: its jumps against the continuum branch's folds, the
jumps an ideal ramp makes on that branch, and Richardson extrapolation of the fold loads."""

from __future__ import annotations

import math
from typing import Any, Sequence

__all__ = ["compare_jumps", "expected_jumps", "richardson"]


def compare_jumps(jumps: Sequence[Any], folds: Sequence[Any], *, n: float, branch=None) -> list[dict]:
    """Hold each jump against the reference: the nearest reference fold of the right kind (an
    up-ramp jumps at an "upper" fold, a down-ramp at a "lower" one) and the reference's stable
    equilibria at the landing alpha. Returns new dicts with ``reference_alpha``, ``relative_error``
    (|alpha - reference_alpha| / reference_alpha), ``alpha_error`` (signed) and the landing
    comparison added."""
    from drod.reference import stable_solutions

    out = []
    for jump in jumps:
        j = jump.to_dict()
        kind = "upper" if j["direction"] == "up" else "lower"
        cands = [f for f in folds if f.kind == kind]
        if cands:
            f = min(cands, key=lambda f: abs(f.alpha - j["alpha"]))
            j["reference_alpha"] = float(f.alpha)
            j["reference_kind"] = kind
            j["alpha_error"] = float(j["alpha"] - f.alpha)
            j["relative_error"] = float(abs(j["alpha"] - f.alpha) / abs(f.alpha))
        else:
            j["reference_alpha"] = None
            j["reference_kind"] = kind
            j["alpha_error"] = None
            j["relative_error"] = None
        land = j["after"]
        sols = stable_solutions(n, land["alpha"], branch=branch)
        if sols:
            s = min(sols, key=lambda s: abs(s.clamp_curvature - land["clamp_curvature"]))
            j["landing_reference"] = {
                "alpha": float(land["alpha"]),
                "clamp_curvature": float(s.clamp_curvature),
                "tip_x": float(s.tip_x),
                "tip_y": float(s.tip_y),
                "tip_angle": float(s.tip_angle),
            }
            j["landing_clamp_curvature_error"] = float(abs(land["clamp_curvature"] - s.clamp_curvature))
            j["landing_tip_error"] = float(math.hypot(land["tip_x"] - s.tip_x, land["tip_y"] - s.tip_y))
        else:
            j["landing_reference"] = None
            j["landing_clamp_curvature_error"] = None
            j["landing_tip_error"] = None
        out.append(j)
    return out


def richardson(jumps: list[dict], jumps_fine: list[dict], *, order: float = 2.0) -> list[dict]:
    """Extrapolate each fold alpha to N -> infinity from ramps at N (``jumps``) and 2N
    (``jumps_fine``): alpha_R = (2^p alpha_2N - alpha_N) / (2^p - 1), p = ``order`` (the DER is
    second order, tests/test_relax.py). The two ramps must have jumped the same way (same count
    and directions, in order); otherwise ValueError, since pairing folds would be a guess.
    Returns copies of ``jumps`` with ``alpha_fine`` and ``richardson_alpha`` added."""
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
        out.append(j)
    return out


def expected_jumps(path: Sequence[float], folds: Sequence[Any]) -> list[tuple[str, float]]:
    """The jumps an ideal quasi-static ramp along ``path`` makes on the reference branch.

    The stable pieces of the branch lie between consecutive folds: piece k starts at the k-th
    lower fold (piece 0 at the rest shape) and ends at the k-th upper fold (the last piece never
    ends). The filament starts on piece 0 at alpha = 0; ramping up past the upper fold ending its
    piece, it snaps to the next piece; ramping down past the lower fold starting its piece, it snaps
    to the previous one. Returns [(direction, fold alpha), ...] in order. Used to check that a DER
    ramp has not stepped over a fold (or found one that is not there)."""
    uppers = [f.alpha for f in folds if f.kind == "upper"]
    lowers = [f.alpha for f in folds if f.kind == "lower"]
    # piece k: [lowers[k-1], uppers[k]] (folds come in branch order: upper, lower, upper, ...)
    piece, out = 0, []
    for a, b in zip(path, path[1:]):
        if b > a:
            while piece < len(uppers) and uppers[piece] <= b and uppers[piece] >= a:
                out.append(("up", uppers[piece]))
                piece += 1
        else:
            while piece > 0 and lowers[piece - 1] >= b and lowers[piece - 1] <= a:
                out.append(("down", lowers[piece - 1]))
                piece -= 1
    return out
