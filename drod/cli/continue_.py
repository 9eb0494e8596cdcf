"""``drod continue --n N [--alpha-max A] [--out DIR]``: the reference branch and its folds.

Writes DIR/branch.csv (one row per branch point), DIR/folds.json (folds in branch order),
DIR/bifurcation.png, DIR/shapes.png and DIR/hamiltonian.png, and prints the fold table.

A branch that is not a success (status "unresolved": Chebyshev tail above max_tail; or the
continuation stopped: "step_too_small", "max_steps", "start_failed") is not written out: one line
``drod: ...`` on stderr, exit status 1. An (n, alpha_max) whose resolution would exceed the cap
is refused before any work (ValueError: ``drod: error: ...``, exit 2).

folds.json: ``bracket`` is an alpha interval that contains the fold; ``neighbours`` are the alphas
of the accepted branch points on either side of it.

Default --alpha-max: 25 n^3. The last (highest) upper fold of n = 2..7 sits at 22.8 n^3 to within
0.5 % (results/reference/folds.md), and the branch must pass it before it can leave [0, alpha_max],
so 25 n^3 goes just past the last fold with a ~10 % margin.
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


def run(args) -> int:
    from drod.reference import default_alpha_max

    n = number_arg(args.n, "--n")
    alpha_max = default_alpha_max(n) if args.alpha_max is None else number_arg(args.alpha_max, "--alpha-max")
    out = Path(args.out) if args.out is not None else Path(f"out/continue-n{n:g}")

    from drod import plots
    from drod.reference import compute_branch

    branch = compute_branch(n, alpha_max=alpha_max)
    if not branch.success:
        print(f"drod: reference continuation for n = {n:g}, alpha_max = {alpha_max:g} failed "
              f"({branch.status}): {branch.message}; nothing written", file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)

    rows = branch.to_rows()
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
    (out / "folds.json").write_text(json.dumps(folds, indent=2) + "\n")

    if len(branch):
        plots.bifurcation_figure(branch, out / "bifurcation.png")
        sols = plots.pick_solutions(branch, 6)
        plots.shapes_figure(plots.pick_shapes(branch), out / "shapes.png")
        plots.hamiltonian_figure(sols, out / "hamiltonian.png")

    print(f"n = {n:g}, alpha in [0, {alpha_max:g}], M = {branch.n_nodes} Chebyshev intervals: "
          f"{len(branch)} points, {len(branch.folds)} folds ({branch.status}: {branch.message})")
    print(f"{'#':>3} {'index':>6} {'kind':>6} {'alpha':>18} {'clamp_curvature':>18}  bracket")
    for i, f in enumerate(branch.folds):
        print(f"{i:>3} {f.index:>6} {f.kind:>6} {f.alpha:>18.10f} {f.clamp_curvature:>18.10f}  "
              f"[{f.bracket[0]:.10f}, {f.bracket[1]:.10f}]")
    print(f"wrote {out}/branch.csv, folds.json, bifurcation.png, shapes.png, hamiltonian.png")
    return 0
