"""The result vocabulary of drod: every result type carries ``success`` (bool), ``status`` (a string
from its layer's set below) and ``message`` (one sentence for a person). This module is the one
place the sets are listed; each result type's docstring names its set, and the tests hold every
status a layer can produce to its set (tests/test_package.py).

A layer that adds meaning to a lower layer's result wraps it (``relax_from_rest``'s
:class:`drod.der.FromRestResult` holds the :class:`drod.der.RelaxResult` it was made from, unchanged);
no layer edits a result it did not make.

It also holds :class:`NumericalFailure`, the one exception type for a solver that could not produce
an answer (never bad input: that is ``ValueError``, which the command line reports as exit 2).
And :func:`code_versions`, the provenance every stored result carries (a checkpoint, a fold map's
store), so that results of other code are refused instead of resumed. Nothing here imports anything
of drod at import time (it sits at the bottom of the layers, beside quantities.py).
"""

from __future__ import annotations

import functools

__all__ = ["RELAX", "FOLLOW", "FROM_REST", "RAMP", "CONTINUATION", "BRANCH", "FOLD_CURVE", "CUSP", "FOLD_MAP",
           "RICHARDSON", "REFERENCE_CHECK", "SETS", "SUCCESS", "NumericalFailure", "check_status", "code_versions"]

# drod.der.RelaxResult (one relaxation): only "converged" is an equilibrium (stable or not: see
# RelaxResult.stable); "max_iterations" the step cap hit, "diverged" the energy blew up or went
# non-finite (or the Hessian was singular for the tridiagonal methods), "stalled" no
# energy-decreasing step ("preconditioned": the rounding floor).
RELAX = ("converged", "max_iterations", "diverged", "stalled")
# drod.der.FollowResult (the branch from the rest shape followed in one launch): "reached" the
# target (then ``result`` is the relaxation there), "step_underflow" the load step fell below its
# floor (a fold ahead), "budget" the trial steps ran out, "failed" the start state was singular.
FOLLOW = ("reached", "step_underflow", "budget", "failed")
# drod.der.FromRestResult (relax_from_rest: the equilibrium on the branch from the rest shape):
# "converged" the answer; "snapped" the ramp crossed a fold and the state is an equilibrium of
# ANOTHER branch; "failed" the ramp stopped before alpha (its budget, or a relaxation that converged
# to an unstable state or at another load); "not_reached" (drod.der.relax_on_rest_branch only)
# the one-launch path could not reach alpha and a ramp must decide; or the failed relaxation's own
# "max_iterations" / "diverged" / "stalled".
FROM_REST = ("converged", "snapped", "failed", "not_reached", "max_iterations", "diverged", "stalled")
# drod.ramp.RampResult: "completed" the whole path, "failed" it stopped (the message says where).
RAMP = ("completed", "failed")
# drod.reference.continuation.ContinuationResult: "left_domain" (success: p left [p_min, p_max]),
# "max_folds" (success: stopped after the requested folds), "max_steps", "step_too_small",
# "start_failed".
CONTINUATION = ("left_domain", "max_folds", "max_steps", "step_too_small", "start_failed")
# drod.reference.Branch: the continuation's, plus "unresolved" (Chebyshev tail above max_tail) and
# "unlocated_fold" (a fold the secant locator could not pin down: its alpha is only bracketed).
BRANCH = CONTINUATION + ("unresolved", "unlocated_fold")
# drod.reference.foldmap.FoldCurve: "ok", "seed_failed" (Newton on (5) failed at the seed fold),
# "failed" (the continuation stopped inside the window; the message says why).
FOLD_CURVE = ("ok", "seed_failed", "failed")
# drod.reference.foldmap.Cusp: "confirmed" (compute_branch either side shows the pair on one side
# and none on the other), "refuted" (it does not), "unconfirmed" (not checked, or a check branch
# failed), "unlocated" (the secant locator on the curve's n-tangent did not converge).
CUSP = ("confirmed", "refuted", "unconfirmed", "unlocated")
# drod.reference.FoldMap: "complete" (every cusp located, none refuted, and confirmed where a
# confirmation was asked), "unconfirmed" (some cusp not confirmed), "refuted", "unlocated".
FOLD_MAP = ("complete", "unconfirmed", "refuted", "unlocated")
# drod.ramp.RichardsonResult
RICHARDSON = ("completed", "failed")
# drod.ramp.ReferenceCheck: the ramp's jumps against the reference's predicted ones.
REFERENCE_CHECK = ("consistent", "inconsistent")

SETS = {"relax": RELAX, "follow": FOLLOW, "from_rest": FROM_REST, "ramp": RAMP, "continuation": CONTINUATION,
        "branch": BRANCH, "fold_curve": FOLD_CURVE, "cusp": CUSP, "fold_map": FOLD_MAP,
        "richardson": RICHARDSON, "reference_check": REFERENCE_CHECK}
# the statuses that are a success, per set
SUCCESS = {"relax": ("converged",), "follow": ("reached",), "from_rest": ("converged",), "ramp": ("completed",),
           "continuation": ("left_domain", "max_folds"), "branch": ("left_domain", "max_folds"),
           "fold_curve": ("ok",), "cusp": ("confirmed",), "fold_map": ("complete",),
           "richardson": ("completed",), "reference_check": ("consistent",)}


def check_status(layer: str, status: str) -> str:
    """``status`` if it belongs to ``layer``'s set; a status outside it is a bug (RuntimeError)."""
    if status not in SETS[layer]:
        raise RuntimeError(f"status {status!r} is not one of the {layer} statuses {list(SETS[layer])}")
    return status


class NumericalFailure(RuntimeError, ValueError):
    """A solver could not produce the answer asked for (a continuation or Newton refinement that did
    not converge, an unresolved solution): not bad input. The command line catches it before
    ``ValueError`` and reports it as one line ``drod: ...`` and exit 1 (bad input is exit 2).

    It also derives from ValueError only so that code written against the earlier contract
    (``equilibrium`` raised ValueError for these, tests/test_reference.py holds that) keeps
    working; classify with ``except NumericalFailure`` first."""


def code_versions() -> dict:
    """drod's and Warp's versions, ``{"drod": ..., "warp": ..., "source": ...}``: Warp's from its
    distribution metadata (warp is not imported; only the kernel and launch modules do), "unknown"
    in an unusual install rather than a guess; ``source`` a digest of drod's own Python source
    (:func:`source_digest`), since drod's version number does not change with every change of its
    code. A checkpoint and a fold map's store record them; --resume refuses results of other code."""
    from importlib.metadata import PackageNotFoundError, version

    import drod

    try:
        warp = version("warp-lang")
    except PackageNotFoundError:
        warp = "unknown"
    return {"drod": drod.__version__, "warp": warp, "source": source_digest()}


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """The first 12 hex digits of the SHA-256 of every ``*.py`` file of the installed drod package
    (relative path and contents, in sorted order): two runs with the same digest ran the same code."""
    from pathlib import Path

    import drod

    return tree_digest(Path(drod.__file__).resolve().parent)


def tree_digest(root) -> str:
    """:func:`source_digest` of the package tree at ``root`` (a directory)."""
    import hashlib
    from pathlib import Path

    root = Path(root)
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:12]
