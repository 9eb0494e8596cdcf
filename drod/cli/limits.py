"""Up-front cost checks of the commands: what cannot finish (or would exhaust memory) is refused
before any work, with one ``ValueError`` line (``drod: error: ...``, exit 2) saying which limit
and how to stay within it (or why the command line cannot raise it).

One check per command, called right after its arguments are validated:

* ``drod ramp``: the scenario's own checks (drod.ramp.scenario: equilibria, fold_tol, segments)
  and :func:`check_reference` for the branch it is compared against;
* ``drod continue``: :func:`check_reference`;
* ``drod folds``: :func:`check_fold_map` (the seeds' count and the window top's resolution);
* ``drod relax``: :func:`check_segments` and the load increments (drod.cli.relax);
* ``drod fit``: its reference branch is the fit's (drod.fit) to bound.
"""

from __future__ import annotations

import math

__all__ = ["MAX_SEEDS", "check_reference", "check_fold_map", "check_segments", "largest_n"]

# Most compute_branch seeds a fold map may ask for. Each seed is one branch from the rest shape to
# 25 n^3 (0.1-2 s at n = 1-8, results/foldmap/README.md) kept in memory with its fold states; the
# default spacing 1 gives ~10 over a window of width 8. 1000 is a hundred times that, tens of
# minutes of work; --seed-spacing 1e-6 over [1, 3] (2 million seeds) grew past 1.8 GB before it.
MAX_SEEDS = 1000

_NOT_SETTABLE = ("the cap is not settable from the command line: above it the dense solves cost "
                 "O(M^3) and the spectral D2's round-off reaches ~1e-9 (drod.reference.bvp.MAX_NODES; "
                 "the Python API takes ReferenceParams(n_nodes=...))")


def largest_n(alpha_max_of_n, *, margin: float = 0.0) -> float:
    """The largest n (to 1e-3) whose reference at ``alpha_max_of_n(n + margin)`` stays within the
    resolution cap (bisection: the nodes needed grow monotonically with n and alpha)."""
    from drod.reference.bvp import MAX_NODES, nodes_needed

    lo, hi = 0.0, 1.0
    while nodes_needed(hi + margin, alpha_max_of_n(hi + margin)) <= MAX_NODES and hi < 1e6:
        lo, hi = hi, 2 * hi
    while hi - lo > 1e-3:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if nodes_needed(mid + margin, alpha_max_of_n(mid + margin)) <= MAX_NODES else (lo, mid)
    return math.floor(lo * 1000) / 1000


def check_reference(n: float, alpha_max: float, *, what: str, fix: str) -> None:
    """Refuse a reference branch for ``n`` up to ``alpha_max`` whose resolution exceeds the cap
    (compute_branch would refuse it with advice for the Python API); ``what`` names the branch in
    the command's words, ``fix`` says what a command-line user can change."""
    from drod.reference.bvp import MAX_NODES, nodes_needed

    m = nodes_needed(n, alpha_max)
    if m > MAX_NODES:
        raise ValueError(f"{what} (n = {n:g} up to alpha = {alpha_max:g}) needs ~{m} Chebyshev intervals, above "
                         f"the cap {MAX_NODES}: {fix}; {_NOT_SETTABLE}")


def check_fold_map(n_min: float, n_max: float, *, seed_spacing: float) -> int:
    """Refuse a fold map that cannot finish: more than :data:`MAX_SEEDS` seeds, or a seed branch
    at n_max (up to 25 n^3) beyond the reference's resolution cap. Returns the number of seeds."""
    # the seeds of drod.reference.foldmap: both ends and every multiple of the spacing inside
    seeds = 2 + max(0, math.ceil(n_max / seed_spacing) - math.floor(n_min / seed_spacing) - 1)
    if seeds > MAX_SEEDS:
        raise ValueError(f"--seed-spacing {seed_spacing:g} over [{n_min:g}, {n_max:g}] is {seeds} compute_branch "
                         f"seeds, more than {MAX_SEEDS} (each a branch kept in memory, 0.1-2 s); raise "
                         f"--seed-spacing to at least {(n_max - n_min) / (MAX_SEEDS - 2):.3g}")
    from drod.reference import default_alpha_max  # after the count: that refusal needs no import

    check_reference(n_max, default_alpha_max(n_max), what=f"the seed branch at --n-max {n_max:g}",
                    fix=f"lower --n-max to at most {largest_n(default_alpha_max):g}")
    return seeds


def check_segments(segments: int, *, flag: str = "--segments") -> None:
    """Refuse more DER edges than drod.ramp.scenario.MAX_SEGMENTS (the same cap a scenario has)."""
    from drod.ramp.scenario import MAX_SEGMENTS

    if segments > MAX_SEGMENTS:
        raise ValueError(f"{flag} {segments} is more than {MAX_SEGMENTS} edges (a few tens of arrays of N doubles "
                         f"per relaxation: ~200 MB at the cap, gigabytes above it); the cap is "
                         "drod.ramp.scenario.MAX_SEGMENTS, not settable from the command line (N = 10 n "
                         "resolves a rod, README 'Resolution')")
