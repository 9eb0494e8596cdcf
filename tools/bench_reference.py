"""Benchmark and fold table of the spectral reference branch (drod.reference).

For n = 2..6: wall time of compute_branch(n, alpha_max=25 n^3) (the CLI default, just past the
last fold), median of --repeats runs; the fold table; the change of every fold when the number of
Chebyshev intervals M is doubled. n = 7 is run once (plus its doubled-M check). For every n the
2(n-1) fold hypothesis is checked, and local minima of the lowest stability eigenvalue that do not
reach zero ("near folds": a fold pair that has disappeared through a cusp) are located by golden
section in alpha.

Peers in the same run: XPPAUT's AUTO (optional extra ``auto``: xpplab) for the branch of n = 2
(alpha 0 -> 400) and n = 3..7 (0 -> 25 n^3; --auto-ns), and scipy's solve_bvp for one equilibrium (n = 2,
alpha = 100) at equal accuracy: median wall and CPU time of --repeats warm runs, both fold
tables, each solver's fold change at its own doubled resolution.

Writes results/reference/bench.json, results/reference/folds.md and results/reference/peers.md
and prints them.

    python tools/bench_reference.py [--repeats 5] [--out results/reference] [--no-auto]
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
from drod.reference import ReferenceParams, Solution, auto_nodes, compute_branch, equilibrium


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

# AUTO's settings (issue 13: its best setup on the minimal three-equation system)
AUTO_SETTINGS = dict(ncol=4, epsl=1e-8, epsu=1e-8, epss=1e-6, dsmax=5.0, ds=0.5, dsmin=1e-6, nmax=5000, npr=5000)


def timed(fn, repeats):
    """fn() once to warm up, then ``repeats`` timed runs: (last result, walls [s], cpus [s])."""
    out = fn()
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return out, walls, cpus


def _med(xs):
    return statistics.median(xs)


def _fold_diff(a, b):
    """Max |a_i - b_i| and max relative, or None when the fold counts differ."""
    if len(a) != len(b) or not a:
        return None, None
    d = [abs(x - y) for x, y in zip(a, b)]
    return max(d), max(di / abs(y) for di, y in zip(d, b))


def auto_folds(path, alpha_max, ntst):
    import xpplab

    m = xpplab.load(str(path))
    m.run()
    d = m.auto.start("bvp", "a", ntst=ntst, parmin=-1.0, parmax=alpha_max, **AUTO_SETTINGS)
    return [p.value for p in d.special() if p.type == "LP"]


def peer_auto(n, alpha_max, repeats):
    """drod.reference.compute_branch against XPPAUT's AUTO (PyPI xpplab) on the same BVP and
    alpha range, in the same process: median wall and CPU time of ``repeats`` warm runs each
    (AUTO's run includes loading the model and integrating the rest shape, ~1 ms), both fold
    tables, each fold's change at the solver's own doubled resolution (M -> 2M, ntst 40 -> 80).
    None if xpplab is not installed."""
    try:
        import xpplab
    except ImportError:
        return None
    import tempfile

    b, dw, dc = timed(lambda: compute_branch(n, alpha_max=alpha_max), repeats)
    m = b.n_nodes
    b2 = compute_branch(n, alpha_max=alpha_max, params=ReferenceParams(n_nodes=2 * m))
    ours = [f.alpha for f in b.folds]
    ours2 = [f.alpha for f in b2.folds]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rod.ode"
        path.write_text(_AUTO_ODE.format(n=n, u0=-2 * math.pi * n))
        af, aw, ac = timed(lambda: auto_folds(path, alpha_max, 40), repeats)
        af2 = auto_folds(path, alpha_max, 80)
    d_abs, d_rel = _fold_diff(ours, ours2)
    a_abs, a_rel = _fold_diff(af, af2)
    # AUTO's folds matched to drod's (nearest): AUTO may miss folds
    match = []
    for a in af:
        k = int(np.argmin([abs(a - x) for x in ours])) if ours else None
        match.append(None if k is None else abs(a - ours[k]) / ours[k])
    return {
        "n": n, "alpha_max": alpha_max, "repeats": repeats, "xpplab_version": getattr(xpplab, "__version__", "?"),
        "auto_settings": {"ntst": 40, **AUTO_SETTINGS},
        "reference": {"n_nodes": m, "points": len(b), "rejected": b.n_rejected, "status": b.status,
                      "wall_s_median": _med(dw), "cpu_s_median": _med(dc), "wall_s_all": dw, "cpu_s_all": dc,
                      "folds": ours, "kinds": [f.kind for f in b.folds], "folds_doubled_M": ours2,
                      "doubled_max_abs_change": d_abs, "doubled_max_rel_change": d_rel},
        "auto": {"wall_s_median": _med(aw), "cpu_s_median": _med(ac), "wall_s_all": aw, "cpu_s_all": ac,
                 "folds": af, "folds_ntst80": af2, "doubled_max_abs_change": a_abs, "doubled_max_rel_change": a_rel,
                 "rel_diff_to_reference_fold": match, "missed_folds": len(ours) - len(af)},
        "ratio_wall": _med(dw) / _med(aw), "ratio_cpu": _med(dc) / _med(ac),
    }


def _bvp_solve(n, alpha, tol):
    from scipy.integrate import solve_bvp

    k = 2 * math.pi * n
    x = np.linspace(0.0, 1.0, 41)
    y = np.vstack([-k * x, -k * np.ones_like(x)])  # the rest shape: exact at alpha = 0
    return solve_bvp(lambda s, y: np.vstack([y[1], alpha * (1 - s) * np.cos(y[0])]),
                     lambda ya, yb: np.array([ya[0], yb[1] + k]), x, y, tol=tol, max_nodes=200000)


def peer_solve_bvp(n, alpha, repeats, tols=(1e-6, 1e-7, 1e-8, 1e-9)):
    """reference.equilibrium(n, alpha) against scipy.integrate.solve_bvp (from the rest shape,
    41 nodes, at each tol). Error = max |theta - theta_ref| on 201 points, theta_ref =
    equilibrium at twice the default M (whose own uncertainty, ~1e-10, is its change from 1.5x M).
    "Equal accuracy": the fastest solve_bvp whose error is <= drod's default error (or, if none
    is, the most accurate one)."""
    try:
        from scipy.integrate import solve_bvp  # noqa: F401  (the test extra; used in _bvp_solve)
    except ImportError:
        return None
    s = np.linspace(0.0, 1.0, 201)
    m = auto_nodes(n, alpha)
    ref = equilibrium(n, alpha, params=ReferenceParams(n_nodes=2 * m))
    ref15 = equilibrium(n, alpha, params=ReferenceParams(n_nodes=int(8 * math.ceil(1.5 * m / 8))))
    ref_unc = float(np.max(np.abs(ref15.theta(s) - ref.theta(s))))
    sol, dw, dc = timed(lambda: equilibrium(n, alpha), repeats)
    e_d = float(np.max(np.abs(sol.theta(s) - ref.theta(s))))
    rows = []
    for tol in tols:
        r, bw, bc = timed(lambda: _bvp_solve(n, alpha, tol), repeats)
        err = float(np.max(np.abs(r.sol(s)[0] - ref.theta(s)))) if r.status == 0 else math.nan
        rows.append({"tol": tol, "status": int(r.status), "nodes": int(r.x.size), "error": err,
                     "wall_s_median": _med(bw), "cpu_s_median": _med(bc)})
    ok = [r for r in rows if r["error"] <= e_d]
    pick = min(ok, key=lambda r: r["cpu_s_median"]) if ok else min(rows, key=lambda r: r["error"])
    return {"n": n, "alpha": alpha, "repeats": repeats, "reference_uncertainty": ref_unc,
            "equilibrium": {"n_nodes": m, "error": e_d, "wall_s_median": _med(dw), "cpu_s_median": _med(dc),
                            "wall_s_all": dw, "cpu_s_all": dc},
            "solve_bvp": rows, "equal_accuracy_tol": pick["tol"],
            "ratio_wall": _med(dw) / pick["wall_s_median"], "ratio_cpu": _med(dc) / pick["cpu_s_median"]}


def peers_markdown(autos, bvp, machine):
    lines = ["# The reference solver against AUTO and scipy.integrate.solve_bvp", "",
             "Generated by `python tools/bench_reference.py` (same process, warm, median of the given number "
             "of runs; CPU = time.process_time, wall = time.perf_counter). AUTO: XPPAUT's AUTO via xpplab on "
             "theta' = k, k' = alpha (1-s) cos theta, s' = 1, theta(0) = 0, k(1) = -2 pi n, s(0) = 0, ntst 40, "
             "ncol 4, epsl = epsu = 1e-8, epss = 1e-6, dsmax 5. Fold accuracy: each solver's largest fold change "
             "at its own doubled resolution (drod M -> 2M, AUTO ntst 40 -> 80).", "",
             "| n | alpha range | drod CPU [s] | drod wall [s] | AUTO CPU [s] | AUTO wall [s] | ratio drod/AUTO (CPU, wall) | drod folds | AUTO folds | drod doubled-M rel change | AUTO doubled-ntst rel change |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for a in autos:
        r, u = a["reference"], a["auto"]
        f = lambda x: "n/a" if x is None else f"{x:.1e}"  # noqa: E731
        lines.append(f"| {a['n']} | 0 - {a['alpha_max']:g} | {r['cpu_s_median']:.3f} | {r['wall_s_median']:.3f} | "
                     f"{u['cpu_s_median']:.3f} | {u['wall_s_median']:.3f} | {a['ratio_cpu']:.2f}, {a['ratio_wall']:.2f} | "
                     f"{len(r['folds'])} | {len(u['folds'])} | {f(r['doubled_max_rel_change'])} | "
                     f"{f(u['doubled_max_rel_change'])} |")
    for a in autos:
        lines += ["", f"Folds, n = {a['n']} (alpha; AUTO's matched to the nearest drod fold):", "",
                  "| # | kind | drod | drod at 2M | AUTO ntst 40 |", "|---|---|---|---|---|"]
        af = list(a["auto"]["folds"])
        for i, (x, k) in enumerate(zip(a["reference"]["folds"], a["reference"]["kinds"])):
            x2 = a["reference"]["folds_doubled_M"][i] if i < len(a["reference"]["folds_doubled_M"]) else math.nan
            near = min(af, key=lambda y: abs(y - x)) if af else None
            au = f"{near:.10f}" if near is not None and abs(near - x) < 1e-4 * x else "missed"
            lines.append(f"| {i} | {k} | {x:.10f} | {x2:.10f} | {au} |")
    if bvp is not None:
        e = bvp["equilibrium"]
        lines += ["", f"Single equilibrium, n = {bvp['n']}, alpha = {bvp['alpha']:g} (below the first fold): "
                  "error = max |theta - theta_ref| on 201 points, theta_ref = equilibrium at 2M (its own "
                  f"uncertainty {bvp['reference_uncertainty']:.1e}).", "",
                  "| solver | setting | error | CPU [ms] | wall [ms] |", "|---|---|---|---|---|",
                  f"| drod `equilibrium()` | M = {e['n_nodes']} | {e['error']:.1e} | {1e3 * e['cpu_s_median']:.1f} | "
                  f"{1e3 * e['wall_s_median']:.1f} |"]
        for r in bvp["solve_bvp"]:
            lines.append(f"| solve_bvp | tol {r['tol']:g} ({r['nodes']} nodes) | {r['error']:.1e} | "
                         f"{1e3 * r['cpu_s_median']:.1f} | {1e3 * r['wall_s_median']:.1f} |")
        lines += ["", f"Ratio drod / solve_bvp at equal accuracy (solve_bvp tol {bvp['equal_accuracy_tol']:g}): "
                  f"{bvp['ratio_cpu']:.2f} CPU, {bvp['ratio_wall']:.2f} wall."]
    lines += ["", f"Machine: {machine['platform']}, {machine['cpu_count']} CPUs, load average at start/end "
              f"{machine['loadavg_at_start'][0]:.1f}/{machine.get('loadavg_at_end', [math.nan])[0]:.1f} (shared: "
              "compare the ratios, measured in one run)."]
    return "\n".join(lines) + "\n"


def run_one(n, repeats):
    am = default_alpha_max(n)
    b, times, cpus = timed(lambda: compute_branch(n, alpha_max=am), repeats)
    m = auto_nodes(n, am)
    b2 = compute_branch(n, alpha_max=am, params=ReferenceParams(n_nodes=2 * m))
    same = len(b2.folds) == len(b.folds)
    dmax = max((abs(f1.alpha - f2.alpha) / f1.alpha for f1, f2 in zip(b.folds, b2.folds)), default=0.0)
    return b, {
        "n": n, "alpha_max": am, "n_nodes": b.n_nodes, "points": len(b), "rejected_steps": b.n_rejected,
        "status": b.status, "runs": repeats, "wall_time_s_median": statistics.median(times),
        "wall_time_s_all": times, "cpu_time_s_median": statistics.median(cpus), "cpu_time_s_all": cpus,
        "folds": len(b.folds), "hypothesis_2(n-1)": len(b.folds) == 2 * (n - 1),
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
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="results/reference")
    ap.add_argument("--ns", default="2,3,4,5,6")
    ap.add_argument("--once", default="7", help="windings run once (comma list, may be empty)")
    ap.add_argument("--no-auto", action="store_true", help="skip the optional XPPAUT/AUTO peer timing")
    ap.add_argument("--auto-ns", default="2,3,4,5,6,7",
                    help="windings timed against AUTO (n = 2: alpha 0 -> 400, else 0 -> 25 n^3)")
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
              f"M = {r['n_nodes']}, {r['points']} points, median {r['wall_time_s_median']:.2f} s wall, "
              f"{r['cpu_time_s_median']:.2f} s CPU "
              f"over {r['runs']} runs, doubled-M max rel fold change {r['doubled_M_max_rel_fold_change']:.1e}, "
              f"near folds {r['near_folds']}", flush=True)
    autos = []
    if not args.no_auto:
        for n in [int(x) for x in args.auto_ns.split(",") if x]:
            am = 400.0 if n == 2 else default_alpha_max(n)  # n = 2: the range 0 -> 400
            a = peer_auto(n, am, args.repeats)
            if a is None:
                print("xpplab not installed: AUTO comparison skipped (pip install drod[auto])", flush=True)
                break
            autos.append(a)
            print(f"n = {n}, alpha 0 -> {am:g}: drod {a['reference']['cpu_s_median']:.3f} s CPU "
                  f"({a['reference']['wall_s_median']:.3f} s wall), AUTO {a['auto']['cpu_s_median']:.3f} s CPU "
                  f"({a['auto']['wall_s_median']:.3f} s wall): ratio {a['ratio_cpu']:.2f} CPU, {a['ratio_wall']:.2f} "
                  f"wall; folds drod {len(a['reference']['folds'])}, AUTO {len(a['auto']['folds'])}; doubled-resolution "
                  f"rel change drod {a['reference']['doubled_max_rel_change']}, AUTO {a['auto']['doubled_max_rel_change']}",
                  flush=True)
    # a single solve takes ~10 ms: three times the repeats, so that one noisy run on the shared
    # machine cannot move the median
    bvp = peer_solve_bvp(2, 100.0, 3 * args.repeats)
    if bvp is not None:
        print(f"equilibrium(2, 100): {1e3 * bvp['equilibrium']['cpu_s_median']:.1f} ms CPU, error "
              f"{bvp['equilibrium']['error']:.1e}; solve_bvp at equal accuracy (tol {bvp['equal_accuracy_tol']:g}): "
              f"ratio {bvp['ratio_cpu']:.2f} CPU, {bvp['ratio_wall']:.2f} wall", flush=True)
    machine["loadavg_at_end"] = os.getloadavg()
    (out / "bench.json").write_text(json.dumps({"machine": machine, "results": results, "auto_peer": autos,
                                                "solve_bvp_peer": bvp}, indent=2) + "\n")
    peers_md = peers_markdown(autos, bvp, machine)
    (out / "peers.md").write_text(peers_md)
    print(peers_md)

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
    lines += ["", "| n | folds | 2(n-1) holds | M | points | median wall (CPU) time [s] | |d| doubled M | "
              "last upper fold / n^3 | near folds (alpha, min eigenvalue > 0) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        nf = "; ".join(f"{x['alpha']:.3f}, {x['min_eigenvalue']:.4f}" for x in r["near_folds"]) or "-"
        lines.append(f"| {r['n']} | {r['folds']} | {'yes' if r['hypothesis_2(n-1)'] else 'NO'} | {r['n_nodes']} | "
                     f"{r['points']} | {r['wall_time_s_median']:.2f} ({r['cpu_time_s_median']:.2f}), {r['runs']} runs | "
                     f"{r['doubled_M_max_rel_fold_change']:.1e} | {r['last_upper_fold_over_n3']:.3f} | {nf} |")
    lines += ["", "Peers (AUTO, scipy's solve_bvp), in the same run: peers.md."]
    lines += ["", f"Machine: {machine['platform']}, {machine['cpu_count']} CPUs, Python {machine['python']}, "
              f"numpy {machine['numpy']}, OPENBLAS_NUM_THREADS={machine['OPENBLAS_NUM_THREADS']} "
              "(the solver itself uses 1 BLAS thread), load average at start/end "
              f"{machine['loadavg_at_start'][0]:.1f}/{machine['loadavg_at_end'][0]:.1f} "
              "(shared machine: times are upper bounds)."]
    md = "\n".join(lines) + "\n"
    (out / "folds.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
