"""Sweep: the one-launch branch follower (drod.der.follow_batch, the fast path of `drod relax`)
against the ramp engine (run_ramp on (0, alpha) in steps of 5), over n and alpha.

For every (n, alpha) on a grid up to 1.25x the first fold of the rest-shape branch (from
drod.reference.compute_branch), plus loads 1e-2 .. 1e-4 (relative) either side of the ramp's
first jump: the follower must either reach alpha on the equilibrium the ramp
reaches without a jump (max edge-angle difference < 1e-8 rad), or not reach it (then
relax_from_rest falls back to the ramp). "wrong" counts a reached state that differs from the
ramp's, or a reached alpha past a ramp jump: it must be 0.

Writes results/relax/follow_check.md / .json and prints the table.
Usage: python tools/check_follow.py [--N 100] [--points 24] [--out results/relax]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from drod.der import RodProblem
from drod.der.relax import follow_batch
from drod.reference import compute_branch
from drod.ramp import RampParams, run_ramp

NS = [1.2, 1.48, 2.0, 2.5, 3.0, 3.717, 4.0, 5.0, 6.0, 6.95, 7.0, 7.1, 8.0]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--points", type=int, default=24)
    ap.add_argument("--out", default="results/relax")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    for n in NS:
        N = max(args.N, int(np.ceil(20 * n)))
        branch = compute_branch(n, alpha_max=4000.0)
        uppers = [f.alpha for f in branch.folds if f.kind == "upper"]
        first = uppers[0] if uppers else 4000.0
        alphas = np.linspace(first / args.points, 1.25 * first, args.points)
        ramp = run_ramp(n, N, RampParams(path=(0.0, float(alphas[-1])), step=5.0), allow_coarse=True)
        jump_at = ramp.jumps[0].bracket[0] if ramp.jumps else np.inf
        recs = {round(r.alpha, 9): r for r in ramp.records}
        if ramp.jumps:  # and loads closing in on the ramp's jump from both sides
            near = np.array([1 - 1e-2, 1 - 3e-3, 1 - 1e-3, 1 - 3e-4, 1 - 1e-4, 1 + 1e-4, 1 + 1e-3, 1 + 1e-2]) * jump_at
            alphas = np.sort(np.concatenate((alphas, near)))
        res = follow_batch([RodProblem(n, float(a), N, allow_coarse=True) for a in alphas])
        reached = fallback = wrong = 0
        worst = 0.0
        for a, f in zip(alphas, res):
            if f.path != "reached":
                fallback += 1
                continue
            reached += 1
            if a > jump_at:
                wrong += 1
                continue
            # the ramp's equilibrium at exactly this alpha: relax_from_rest's ramp would give it; take
            # a ramp to alpha itself (steps of 5, the same engine)
            ref = recs.get(round(float(a), 9))
            if ref is None:
                ref_phi = run_ramp(n, N, RampParams(path=(0.0, float(a)), step=5.0), allow_coarse=True).last_result.phi
            else:
                ref_phi = ref.phi
            d = float(np.max(np.abs(f.result.phi - ref_phi)))
            worst = max(worst, d)
            if d > 1e-8:
                wrong += 1
        below = [a for a in alphas if a < jump_at]
        rows.append({"n": n, "N": N, "first_fold_reference": first, "ramp_first_jump": None if not ramp.jumps else ramp.jumps[0].alpha,
                     "points": int(len(alphas)), "below_jump": len(below), "reached": reached, "fallback": fallback,
                     "wrong": wrong, "worst_dphi": worst,
                     "highest_reached_fraction_of_jump": float(max((a / jump_at for a, f in zip(alphas, res) if f.path == "reached"), default=0.0))})
        print(rows[-1], flush=True)
    lines = ["# The one-launch branch follower against the ramp engine", "",
             f"`python tools/check_follow.py --N {args.N} --points {args.points}`: per n, {args.points} loads up to 1.25x the "
             "reference's first upper fold and 8 within 1e-2 .. 1e-4 (relative) of the ramp's first jump, either side; "
             "the ramp in steps of 5 to the same loads. `wrong` = a reached state that is "
             "not the ramp's (> 1e-8 rad) or lies past the ramp's first jump.", "",
             "| n | N | first fold (reference) | ramp's first jump | loads below it | reached | fell back to the ramp | wrong | worst \\|dphi\\| [rad] | highest reached / jump |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['n']:g} | {r['N']} | {r['first_fold_reference']:.4f} | "
                     f"{'-' if r['ramp_first_jump'] is None else format(r['ramp_first_jump'], '.4f')} | {r['below_jump']} | "
                     f"{r['reached']} | {r['fallback']} | {r['wrong']} | {r['worst_dphi']:.1e} | {r['highest_reached_fraction_of_jump']:.4f} |")
    lines += ["", f"Total wall time {time.perf_counter() - t0:.0f} s."]
    md = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "follow_check.json").write_text(json.dumps(rows, indent=2) + "\n")
    (out / "follow_check.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
