"""Benchmark and fold table of the spectral reference branch (drod.reference).

For n = 2..6: wall time of compute_branch(n, alpha_max=25 n^3) (the CLI default, just past the
last fold), median of --repeats runs; the fold table; the change of every fold when the number of
Chebyshev intervals M is doubled. n = 7 is run once (plus its doubled-M check). For every n the
2(n-1) fold hypothesis is checked, and local minima of the lowest stability eigenvalue that do not
reach zero ("near folds": a fold pair that has disappeared through a cusp) are located by golden
section in alpha.

Writes results/reference/bench.json and results/reference/folds.md and prints both.

    python tools/bench_reference.py [--repeats 3] [--out results/reference]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from drod.reference import default_alpha_max
from drod.reference.continuation import newton_fixed_p
from drod.reference import ReferenceParams, Solution, auto_nodes, compute_branch


def near_folds(branch):
    """Interior local minima of min_eigenvalue > 0 (not folds), refined by golden section."""
    lam = branch.min_eigenvalue
    out = []
    for k in range(1, len(branch) - 1):
        if not (lam[k] < lam[k - 1] and lam[k] < lam[k + 1] and lam[k] > 0):
            continue
        if not (branch.stable[k - 1] and branch.stable[k + 1]):
            continue
        if abs(lam[k]) > 0.25 * math.pi**2 / 4:  # only pronounced dips (well below pi^2/4)
            continue
        a0, a1 = sorted((branch.alpha[k - 1], branch.alpha[k + 1]))
        if np.sign(branch.alpha[k] - branch.alpha[k - 1]) != np.sign(branch.alpha[k + 1] - branch.alpha[k]):
            continue  # a fold region, not a monotone dip
        prob = branch.problem()
        guess = branch.theta_nodes[k]

        def lam_at(a):
            th = newton_fixed_p(prob, guess, a)
            return Solution(branch.n, a, th, branch.grid).min_eigenvalue if th is not None else math.inf

        g = (math.sqrt(5) - 1) / 2
        lo, hi = a0, a1
        c, d = hi - g * (hi - lo), lo + g * (hi - lo)
        fc, fd = lam_at(c), lam_at(d)
        for _ in range(60):
            if fc < fd:
                hi, d, fd = d, c, fc
                c = hi - g * (hi - lo)
                fc = lam_at(c)
            else:
                lo, c, fc = c, d, fd
                d = lo + g * (hi - lo)
                fd = lam_at(d)
            if hi - lo < 1e-7 * hi:
                break
        out.append({"alpha": 0.5 * (lo + hi), "min_eigenvalue": min(fc, fd)})
    return out


_AUTO_ODE = """# hanging naturally curved rod: th'' = a (1-s) cos th, th(0) = 0, th'(1) = -2 pi n
par a=0, n={n}
init th=0, u={u0!r}, ss=0
th'=u
u'=a*(1-ss)*cos(th)
ss'=1
b th
b u'+2*pi*n
b ss
@ total=1, dt=0.001, meth=rk4
done
"""


def run_auto(n, alpha_max, repeats, ntst_list=(40, 80)):
    """Optional peer: XPPAUT's AUTO (PyPI xpplab) on the same BVP, alpha 0 -> alpha_max.

    Each run loads the model fresh (time includes the integration to the rest shape at a = 0,
    which is exact: theta = -2 pi n s). Returns None if xpplab is not installed."""
    try:
        import xpplab
    except ImportError:
        return None
    import tempfile

    ref = compute_branch(n, alpha_max=alpha_max)
    ours = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        compute_branch(n, alpha_max=alpha_max)
        ours.append(time.perf_counter() - t0)
    out = {"n": n, "alpha_max": alpha_max, "xpplab_version": getattr(xpplab, "__version__", "?"),
           "reference_wall_time_s_median": statistics.median(ours),
           "reference_folds": [f.alpha for f in ref.folds], "auto": []}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rod.ode"
        path.write_text(_AUTO_ODE.format(n=n, u0=-2 * math.pi * n))
        for ntst in ntst_list:
            times, folds = [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                m = xpplab.load(str(path))
                m.run()
                d = m.auto.start("bvp", "a", ntst=ntst, nmax=5000, ds=0.5, dsmin=1e-6, dsmax=5.0,
                                 parmin=-1.0, parmax=alpha_max, npr=5000)
                times.append(time.perf_counter() - t0)
                folds = [p.value for p in d.special() if p.type == "LP"]
            rel = (max(abs(a - b) / b for a, b in zip(folds, out["reference_folds"]))
                   if len(folds) == len(ref.folds) and folds else None)
            out["auto"].append({"ntst": ntst, "ncol": 4, "wall_time_s_median": statistics.median(times),
                                "wall_time_s_all": times, "folds": folds, "max_rel_diff_vs_reference": rel})
    return out


def run_one(n, repeats):
    am = default_alpha_max(n)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        b = compute_branch(n, alpha_max=am)
        times.append(time.perf_counter() - t0)
    m = auto_nodes(n, am)
    b2 = compute_branch(n, alpha_max=am, params=ReferenceParams(n_nodes=2 * m))
    same = len(b2.folds) == len(b.folds)
    dmax = max((abs(f1.alpha - f2.alpha) / f1.alpha for f1, f2 in zip(b.folds, b2.folds)), default=0.0)
    return b, {
        "n": n, "alpha_max": am, "n_nodes": b.n_nodes, "points": len(b), "rejected_steps": b.n_rejected,
        "status": b.status, "runs": repeats, "wall_time_s_median": statistics.median(times),
        "wall_time_s_all": times, "folds": len(b.folds), "hypothesis_2(n-1)": len(b.folds) == 2 * (n - 1),
        "doubled_M_same_fold_count": same, "doubled_M_max_rel_fold_change": dmax,
        "hamiltonian_spread_max": float(np.max(b.hamiltonian_spread)),
        "last_upper_fold_over_n3": max((f.alpha for f in b.folds if f.kind == "upper"), default=float("nan")) / n**3,
        "near_folds": near_folds(b),
        "fold_table": [{"index": f.index, "kind": f.kind, "alpha": f.alpha, "clamp_curvature": f.clamp_curvature,
                        "tip_angle": f.tip_angle, "tip_x": f.tip_x, "tip_y": f.tip_y,
                        "bracket": list(f.bracket), "located": f.located} for f in b.folds],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="results/reference")
    ap.add_argument("--ns", default="2,3,4,5,6")
    ap.add_argument("--once", default="7", help="windings run once (comma list, may be empty)")
    ap.add_argument("--no-auto", action="store_true", help="skip the optional XPPAUT/AUTO peer timing")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine = {"platform": platform.platform(), "processor": platform.processor(), "cpu_count": os.cpu_count(),
               "python": platform.python_version(), "numpy": np.__version__,
               "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
               "loadavg_at_start": os.getloadavg()}
    results = []
    ns = [float(x) if "." in x else int(x) for x in args.ns.split(",") if x]
    once = [int(x) for x in args.once.split(",") if x]
    for n in ns + once:
        _, r = run_one(n, args.repeats if n in ns else 1)
        results.append(r)
        print(f"n = {n}: {r['folds']} folds (2(n-1) = {2 * (n - 1)}: {r['hypothesis_2(n-1)']}), "
              f"M = {r['n_nodes']}, {r['points']} points, median {r['wall_time_s_median']:.2f} s "
              f"over {r['runs']} runs, doubled-M max rel fold change {r['doubled_M_max_rel_fold_change']:.1e}, "
              f"near folds {r['near_folds']}", flush=True)
    auto = None if args.no_auto else run_auto(2, 400.0, args.repeats)
    if auto is not None:
        print(f"AUTO peer (xpplab {auto['xpplab_version']}), n = 2, alpha 0 -> 400: reference "
              f"{auto['reference_wall_time_s_median']:.2f} s; " + "; ".join(
                  f"AUTO ntst={a['ntst']}: {a['wall_time_s_median']:.2f} s, folds {a['folds']}, "
                  f"max rel diff {a['max_rel_diff_vs_reference']}" for a in auto["auto"]), flush=True)
    machine["loadavg_at_end"] = os.getloadavg()
    (out / "bench.json").write_text(json.dumps({"machine": machine, "results": results, "auto_peer": auto},
                                               indent=2) + "\n")

    lines = ["# Folds of the branch from the rest shape (drod.reference)", "",
             "Generated by `python tools/bench_reference.py` (Chebyshev collocation + pseudo-arclength "
             "continuation, alpha_max = 25 n^3). kind: upper = alpha local max along the branch "
             "(an up-ramp jumps there), lower = local min. |d| = max relative change of the fold alphas "
             "when M is doubled.", "",
             "| n | # | kind | alpha | clamp curvature | tip angle | tip x | tip y |",
             "|---|---|------|-------|-----------------|-----------|-------|-------|"]
    for r in results:
        for i, f in enumerate(r["fold_table"]):
            lines.append(f"| {r['n']} | {i} | {f['kind']} | {f['alpha']:.8f} | {f['clamp_curvature']:.8f} | "
                         f"{f['tip_angle']:.6f} | {f['tip_x']:.6f} | {f['tip_y']:.6f} |")
    lines += ["", "| n | folds | 2(n-1) holds | M | points | median wall time [s] | |d| doubled M | "
              "last upper fold / n^3 | near folds (alpha, min eigenvalue > 0) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        nf = "; ".join(f"{x['alpha']:.3f}, {x['min_eigenvalue']:.4f}" for x in r["near_folds"]) or "-"
        lines.append(f"| {r['n']} | {r['folds']} | {'yes' if r['hypothesis_2(n-1)'] else 'NO'} | {r['n_nodes']} | "
                     f"{r['points']} | {r['wall_time_s_median']:.2f} ({r['runs']} runs) | "
                     f"{r['doubled_M_max_rel_fold_change']:.1e} | {r['last_upper_fold_over_n3']:.3f} | {nf} |")
    if auto is not None:
        lines += ["", f"Peer: XPPAUT's AUTO (xpplab {auto['xpplab_version']}, orthogonal collocation, "
                  f"ncol = 4), n = 2, alpha 0 -> 400, median of {args.repeats} runs; reference "
                  f"(this solver, same range): {auto['reference_wall_time_s_median']:.2f} s.", "",
                  "| AUTO ntst | wall time [s] | folds (alpha) | max rel diff vs reference |",
                  "|---|---|---|---|"]
        for a in auto["auto"]:
            d = "n/a" if a["max_rel_diff_vs_reference"] is None else f"{a['max_rel_diff_vs_reference']:.1e}"
            lines.append(f"| {a['ntst']} | {a['wall_time_s_median']:.2f} | "
                         f"{', '.join(f'{x:.8f}' for x in a['folds'])} | {d} |")
    lines += ["", f"Machine: {machine['platform']}, {machine['cpu_count']} CPUs, Python {machine['python']}, "
              f"numpy {machine['numpy']}, OPENBLAS_NUM_THREADS={machine['OPENBLAS_NUM_THREADS']} "
              f"(the solver itself uses 1 BLAS thread), load average at start/end "
              f"{machine['loadavg_at_start'][0]:.1f}/{machine['loadavg_at_end'][0]:.1f} "
              f"(shared machine: times are upper bounds)."]
    md = "\n".join(lines) + "\n"
    (out / "folds.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
