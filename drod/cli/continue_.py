"""``drod continue --n N [--alpha-max A] [--out DIR]``: the reference branch and its folds.

Writes DIR/branch.csv (one row per branch point), DIR/folds.json (folds in branch order),
DIR/bifurcation.png, DIR/shapes.png and DIR/hamiltonian.png, and prints the fold table.

A branch that is not a success (status "unresolved": Chebyshev tail above max_tail; or the
continuation stopped: "step_too_small", "max_steps", "start_failed") is not written out: one line
``drod: ...`` on stderr, exit status 1. An (n, alpha_max) whose resolution would exceed the cap
is refused before any work (ValueError: ``drod: error: ...``, exit 2).

folds.json: ``bracket`` is an alpha interval that contains the fold; ``neighbours`` are the alphas
of the accepted branch points on either side of it.

Default --alpha-max: 25 max(n, 1)^3. The last (highest) upper fold of n = 2..7 sits at 22.8 n^3
to within 0.5 % (results/reference/folds.md), and the branch must pass it before it can leave
[0, alpha_max], so 25 n^3 goes just past the last fold with a ~10 % margin. Below n = 1 there is no
fold (the seed's rule 2(n - 1), results/foldmap) and 25 n^3 vanishes (2.5e-5 at n = 0.01: two
points), so the range is that of n = 1, alpha up to 25, by which the load has turned the tip of a
nearly straight rod (n = 0.01) to ~80 degrees below the horizontal.

Only the branch points inside [0, alpha_max] are written and drawn: the continuation's last step
lands outside the range (that is how it knows it left), and that point is not an answer to the
question asked.

Before any work: DIR is claimed (drod.cli.outdir: a file, read-only, busy or holding another
run's results is refused; --force replaces another run's results) and the resolution the branch
needs is checked (drod.cli.limits.check_reference).

--out-of-plane [--poisson NU] (issue 22): branch.csv gains the column out_of_plane_eigenvalue (the
lowest eigenvalue of the out-of-plane operator, docs/out-of-plane.md (OP1)-(OP2), K/L^2), every fold
entry of folds.json gains the key out_of_plane_eigenvalue (its state's), and folds.json gains, after
the folds, one entry per out-of-plane onset along a stable piece (a planar-stable state losing or
regaining stability out of the plane, located to 1e-10 relative in alpha): the fold entries' keys
with kind "out_of_plane_loss" / "out_of_plane_regain", plus "piece" and "poisson"; the bifurcation
figure marks them. NU is Poisson's ratio in [0, 0.5] (default 0.35); --poisson without
--out-of-plane is refused.

"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from drod.cli.main import number_arg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", required=True, metavar="N",
                        help="number of windings of the rest shape (real > 0)")
    parser.add_argument("--alpha-max", default=None, metavar="A",
                        help="stop when alpha leaves [0, A] (default 25 n^3: just past the last fold)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="output directory (default out/continue-n{N})")
    parser.add_argument("--out-of-plane", action="store_true",
                        help="also the out-of-plane (bend-twist) stability of every state: a column in branch.csv, "
                             "the onsets in folds.json and on the figure")
    parser.add_argument("--poisson", default=None, metavar="NU",
                        help="Poisson's ratio for --out-of-plane, in [0, 0.5] (default 0.35: C = K / (1 + NU))")
    from drod.cli.outdir import add_force_flag

    add_force_flag(parser)


# The default range below n = 1 (see the module docstring): that of n = 1.
SMALL_N_ALPHA_MAX = 25.0


def cli_alpha_max(n: float) -> float:
    """The default --alpha-max: default_alpha_max(n) = 25 n^3, and 25 for n < 1."""
    from drod.reference import default_alpha_max

    return max(default_alpha_max(n), SMALL_N_ALPHA_MAX)


def within_range(branch):
    """``branch`` cut to its leading points with 0 <= alpha <= alpha_max (a Branch of the same
    type, with the folds inside that range)."""
    import dataclasses

    import numpy as np

    a = np.asarray(branch.alpha)
    inside = (a >= 0.0) & (a <= branch.alpha_max)
    k = len(a) if inside.all() else int(np.argmin(inside))
    if k == len(a):
        return branch
    cut = {f.name: getattr(branch, f.name)[:k] for f in dataclasses.fields(branch)
           if isinstance(getattr(branch, f.name), np.ndarray)}
    return dataclasses.replace(branch, folds=[f for f in branch.folds if 0.0 <= f.alpha <= branch.alpha_max], **cut)


def run(args) -> int:
    from drod.cli.limits import check_reference, largest_n
    from drod.cli.outdir import claim

    n = number_arg(args.n, "--n")
    alpha_given = number_arg(args.alpha_max, "--alpha-max")
    out = Path(args.out) if args.out is not None else Path(f"out/continue-n{n:g}")
    poisson = None
    if args.poisson is not None and not args.out_of_plane:
        raise ValueError("--poisson is only used with --out-of-plane")
    if args.out_of_plane:
        from drod.reference.out_of_plane import DEFAULT_POISSON, check_poisson

        poisson = DEFAULT_POISSON if args.poisson is None else check_poisson(number_arg(args.poisson, "--poisson",
                                                                                         allow_zero=True))
    # the directory first: its refusals need no numerical import (None: the default range)
    arguments = {"n": n, "alpha_max": alpha_given}
    if poisson is not None:  # only then: a plain run's manifest stays what it was
        arguments["out_of_plane_poisson"] = poisson
    claim(out, command="continue", arguments=arguments,
          owned=("branch.csv", "folds.json", "bifurcation.png", "shapes.png", "hamiltonian.png"), force=args.force)
    alpha_max = cli_alpha_max(n) if alpha_given is None else alpha_given
    fix = (f"lower --n (at most {largest_n(cli_alpha_max):g} with the default --alpha-max)" if alpha_given is None
           else "lower --alpha-max or --n")
    check_reference(n, alpha_max, what="the branch", fix=fix)

    from drod import plots
    from drod.reference import compute_branch

    branch = compute_branch(n, alpha_max=alpha_max)
    if not branch.success:
        print(f"drod: reference continuation for n = {n:g}, alpha_max = {alpha_max:g} failed "
              f"({branch.status}): {branch.message}; nothing written", file=sys.stderr)
        return 1
    n_all = len(branch)
    branch = within_range(branch)
    oop = None
    if poisson is not None:
        from drod.reference import out_of_plane_onsets

        oop = out_of_plane_onsets(branch, poisson=poisson)
        if oop.status == "branch_failed":
            print(f"drod: out-of-plane stability not computed: {oop.message}; nothing written", file=sys.stderr)
            return 1

    rows = branch.to_rows()
    if oop is not None:
        for r, lam in zip(rows, oop.eigenvalue):
            r["out_of_plane_eigenvalue"] = float(lam)
    with open(out / "branch.csv", "w", newline="") as fh:
        cols = list(rows[0]) if rows else ["alpha"]
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    folds = [{"index": f.index, "kind": f.kind, "alpha": f.alpha, "clamp_curvature": f.clamp_curvature,
              "bracket": [f.bracket[0], f.bracket[1]], "tip_angle": f.tip_angle, "tip_x": f.tip_x,
              "tip_y": f.tip_y, "located": f.located,
              "neighbours": [f.neighbours[0], f.neighbours[1]]} for f in branch.folds]
    if oop is not None:
        from drod.reference import out_of_plane_eigenvalue

        for entry, f in zip(folds, branch.folds):
            entry["out_of_plane_eigenvalue"] = out_of_plane_eigenvalue(f.solution, poisson=poisson)
        folds += [_onset_entry(branch, oop, o) for o in oop.onsets]
    (out / "folds.json").write_text(json.dumps(folds, indent=2) + "\n")

    if len(branch):
        plots.bifurcation_figure(branch, out / "bifurcation.png", onsets=None if oop is None else oop.onsets)
        sols = plots.pick_solutions(branch, 6)
        plots.shapes_figure(plots.pick_shapes(branch), out / "shapes.png")
        plots.hamiltonian_figure(sols, out / "hamiltonian.png")

    print(f"n = {n:g}, alpha in [0, {alpha_max:g}], M = {branch.n_nodes} Chebyshev intervals: "
          f"{len(branch)} points in the range ({n_all - len(branch)} past it not written), {len(branch.folds)} "
          f"folds ({branch.status}: {branch.message})")
    print(f"{'#':>3} {'index':>6} {'kind':>6} {'alpha':>18} {'clamp_curvature':>18}  bracket")
    for i, f in enumerate(branch.folds):
        print(f"{i:>3} {f.index:>6} {f.kind:>6} {f.alpha:>18.10f} {f.clamp_curvature:>18.10f}  "
              f"[{f.bracket[0]:.10f}, {f.bracket[1]:.10f}]")
    if oop is not None:
        print(f"out of plane (nu = {poisson:g}): {oop.message}")
        for o in oop.onsets:
            print(f"    {o.kind:>6} on stable piece {o.piece} at alpha = {o.alpha:.10f}  "
                  f"[{o.bracket[0]:.10f}, {o.bracket[1]:.10f}]{'' if o.located else ' (not located)'}")
        if not oop.success:
            print(f"drod: out-of-plane onsets: {oop.message}", file=sys.stderr)
    print(f"wrote {out}/branch.csv, folds.json, bifurcation.png, shapes.png, hamiltonian.png")
    return 0 if oop is None or oop.success else 1


def _onset_entry(branch, oop, o) -> dict:
    """folds.json's entry for an out-of-plane onset: a fold entry's keys (index = the branch point
    before it: the sign change of out_of_plane_eigenvalue lies between index and index + 1)."""

    lam, a = oop.eigenvalue, branch.alpha
    index = -1
    for k in range(len(branch) - 1):
        if (lam[k] > 0) != (lam[k + 1] > 0) and min(a[k], a[k + 1]) <= o.alpha <= max(a[k], a[k + 1]):
            index = k
            break
    sol = o.solution
    nan = float("nan")
    return {"index": index, "kind": f"out_of_plane_{o.kind}", "alpha": o.alpha,
            "clamp_curvature": sol.clamp_curvature if sol is not None else nan,
            "bracket": [o.bracket[0], o.bracket[1]], "tip_angle": sol.tip_angle if sol is not None else nan,
            "tip_x": sol.tip_x if sol is not None else nan, "tip_y": sol.tip_y if sol is not None else nan,
            "located": o.located,
            "neighbours": [float(a[index]), float(a[index + 1])] if index >= 0 else [nan, nan],
            "piece": o.piece, "poisson": oop.poisson,
            "out_of_plane_eigenvalue": o.mode.eigenvalue if o.mode is not None else nan}
