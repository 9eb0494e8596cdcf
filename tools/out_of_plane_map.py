"""The answer to issue 22: are the stable planar states stable in 3D? (results/out_of_plane/)

For each Poisson ratio nu in --poisson and each winding number n on --n-min..--n-max step --dn,
the reference branch from the rest shape (compute_branch to --alpha-factor n^3, default 80 n^3:
past the last fold (22.8 n^3) and past the load where the last stable piece regains out-of-plane
stability (n = 2: 409 = 51 n^3 at nu = 0.35, 474 = 59 n^3 at nu = 0.5)) and its
out-of-plane stability (drod.reference.out_of_plane_onsets: the lowest eigenvalue of (OP1)-(OP2)
at every branch point, the onsets located to 1e-10 relative in alpha). Writes, as each n is
obtained (resumable: an n already in the file is skipped),

    results/out_of_plane/map.json      per (nu, n): the stable pieces' alpha ranges, the onsets,
                                       the intervals of planar-stable states unstable out of plane
    results/out_of_plane/map.png       those intervals in the (n, alpha) plane, one panel per nu
    results/out_of_plane/n2.png        n = 2 (the seed's experiment): in-plane and out-of-plane
                                       eigenvalues along the branch, and the onset's mode shape

    python tools/out_of_plane_map.py [--n-min 1] [--n-max 8] [--dn 0.5] [--poisson 0 0.35 0.5] [--alpha-factor 80]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from drod import plots
from drod.reference import compute_branch, out_of_plane_onsets

OUT = Path(__file__).resolve().parent.parent / "results" / "out_of_plane"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-min", type=float, default=1.0)
    ap.add_argument("--n-max", type=float, default=8.0)
    ap.add_argument("--dn", type=float, default=0.5)
    ap.add_argument("--poisson", type=float, nargs="+", default=[0.0, 0.35, 0.5])
    ap.add_argument("--alpha-factor", type=float, default=80.0)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "map.json"
    data = json.loads(path.read_text()) if path.exists() else {"rows": []}
    done = {(r["poisson"], r["n"]) for r in data["rows"]}
    ns = np.round(np.arange(args.n_min, args.n_max + 1e-9, args.dn), 6)
    for n in ns:
        n = float(n)
        if all((nu, n) in done for nu in args.poisson):
            continue
        t0 = time.perf_counter()
        branch = compute_branch(n, alpha_max=args.alpha_factor * n**3)
        tb = time.perf_counter() - t0
        for nu in args.poisson:
            if (nu, n) in done:
                continue
            t1 = time.perf_counter()
            res = out_of_plane_onsets(branch, poisson=nu)
            row = {"n": n, "poisson": nu, "alpha_max": branch.alpha_max, "branch_status": branch.status,
                   "status": res.status, "message": res.message,
                   "folds": [[f.kind, f.alpha] for f in branch.folds],
                   "pieces": [[p.index, p.alpha_min, p.alpha_max] for p in branch.stable_pieces],
                   "onsets": [o.to_json() for o in res.onsets],
                   "unstable_intervals": [list(iv) for iv in res.unstable_intervals],
                   "branch_s": tb, "onsets_s": time.perf_counter() - t1}
            data["rows"].append(row)
            path.write_text(json.dumps(data, indent=1) + "\n")  # as obtained
            first = [o["alpha"] for o in row["onsets"] if o["piece"] == 0 and o["kind"] == "loss"]
            print(f"n = {n:g}, nu = {nu:g}: {res.status}; {len(res.onsets)} onsets, first loss on piece 0 at "
                  f"{first[0] if first else None}; {len(row['unstable_intervals'])} unstable intervals "
                  f"({tb:.1f} s branch, {row['onsets_s']:.1f} s onsets)", flush=True)
    plots.out_of_plane_map_figure(data["rows"], args.out / "map.png")
    b2 = compute_branch(2.0, alpha_max=args.alpha_factor * 8.0)
    plots.out_of_plane_branch_figure(b2, {nu: out_of_plane_onsets(b2, poisson=nu) for nu in args.poisson},
                                     args.out / "n2.png")
    print(f"wrote {path}, map.png, n2.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
