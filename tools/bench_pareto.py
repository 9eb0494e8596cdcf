"""Speed against accuracy (drod issue 5): the Pareto chart of every equilibrium solver of drod.

1. Single equilibria, n = 2, alpha = 100 and 175 (5 below the upper fold 180.53), relaxed from the
   rest shape: methods viscous, kinetic, preconditioned, newton x N (25..400) x tol (1e-4, 1e-7,
   1e-10), plus the continuum reference solver (drod.reference.equilibrium) at several Chebyshev
   sizes. Time = median over --repeats of the whole relax() call (Python included) and of the kernel
   launch alone. Errors against the continuum reference (default resolution): shape = max distance
   between the DER nodes and (x(s), y(s)) at the node arclengths; clamp curvature; tip position.
2. The n = 2 hysteresis loop 0 -> 300 -> 0 (step 5) with folds localised to --fold-tol relative:
   drod.ramp.run_ramp per method x N; fold alpha relative error against the reference folds; the
   reference continuation itself (compute_branch) at several sizes. Richardson extrapolation from
   N = 100 and 200 (fold_tol / 10, as `drod ramp --richardson` does).
3. Scaling: fitted exponents of wall time vs N (one equilibrium, the loop); batch throughput
   (rods/s) vs batch size 1..256, one thread vs two (relax_batch(threads=2)).
4. Peer: PyElastica at its best settings (tools/peers/pyelastica_scene.py, optional extra `peers`),
   same scene, n = 2, alpha = 100, N = --peer-N: tip error against drod.equilibrium, CPU and wall
   time (median of --peer-repeats), a curve on the chart; also the issue-5 setup (N = 25), a check
   of its extensibility error (EA x 4) and a stiffer series (EA/EI = 1.6e7). Ratios at equal tip
   accuracy against DER runs timed in the same invocation (relax() and relax_from_rest(),
   preconditioned / newton, N = 25..400, tol 1e-4 and 1e-10): the interpolated DER curve and the
   cheapest DER run at least as accurate. Skipped (and said so) when pyelastica is not installed.

Writes results/pareto/pareto.json, pareto.png, tables.md, the generated parts of summary.md, and
prints the tables.
Usage: python tools/bench_pareto.py [--repeats 3] [--out results/pareto] [--quick] [--no-peers]
       python tools/bench_pareto.py --peer-only   # re-run part 4 alone, merged into the existing
                                                  # pareto.json; chart, tables, summary regenerated
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

from drod import (RampParams, ReferenceParams, RelaxParams, RodModel, RodProblem, compute_branch, equilibrium, relax,
                  relax_batch, relax_from_rest, run_ramp)

N_LIST = [25, 50, 100, 200, 400]
TOLS = [1e-4, 1e-7, 1e-10]
METHODS = ["viscous", "kinetic", "preconditioned", "newton"]
REF_NODES = [12, 16, 24, 32, 48, 64]
BATCHES = [1, 4, 16, 64, 256]
N_WINDINGS = 2.0
LOOP_PATH = (0.0, 300.0, 0.0)
LOOP_STEP = 5.0


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "warp": wp.__version__,
        "numpy": np.__version__,
        "loadavg_start": os.getloadavg(),
    }


def fit_exponent(xs, ys) -> float:
    return float(np.polyfit(np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float)), 1)[0])


def shape_error(nodes: np.ndarray, ref, s: np.ndarray) -> float:
    return float(np.max(np.hypot(nodes[:, 0] - ref.x(s), nodes[:, 1] - ref.y(s))))


def timed(fn, repeats):
    out, walls, cpus = None, [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return out, statistics.median(walls), statistics.median(cpus), walls


# ------------------------------------------------------------------------------------------- 1
def single_equilibria(alphas, Ns, tols, repeats, log):
    rows = []
    for alpha in alphas:
        ref = equilibrium(N_WINDINGS, alpha)
        for method in METHODS:
            for N in Ns:
                m = RodModel(N_WINDINGS, N)
                for tol in tols:
                    p = RelaxParams(method=method, tol=tol)
                    relax(N_WINDINGS, alpha, N, params=p)  # warm (kernel load, workspace)
                    r, wall, cpu, walls = timed(lambda: relax(N_WINDINGS, alpha, N, params=p), repeats)
                    kern = r.wall_s
                    row = {
                        "kind": "single", "method": method, "alpha": alpha, "N": N, "tol": tol,
                        "status": r.status, "stable": r.stable, "iterations": r.iterations, "residual": r.residual,
                        "wall_s": wall, "cpu_s": cpu, "kernel_s": kern, "walls": walls,
                        "shape_error": shape_error(r.nodes, ref, m.s_node) if r.converged else math.nan,
                        "clamp_error": abs(r.clamp_curvature - ref.clamp_curvature),
                        "tip_error": float(math.hypot(r.tip_x - ref.tip_x, r.tip_y - ref.tip_y)),
                    }
                    rows.append(row)
                    log(f"  single {method:>14s} alpha={alpha:g} N={N:4d} tol={tol:.0e}: {r.status:>9s} "
                        f"{r.iterations:6d} steps {1e3 * wall:9.3f} ms  shape {row['shape_error']:.2e}")
        # the continuum solver itself: Chebyshev size vs error (against the default resolution)
        for M in REF_NODES:
            try:
                sol, wall, cpu, walls = timed(lambda: equilibrium(N_WINDINGS, alpha, params=ReferenceParams(n_nodes=M)), max(1, repeats // 2))
            except ValueError as exc:  # too coarse: its fold lies below alpha
                log(f"  single      reference alpha={alpha:g} M={M:4d}: failed ({exc})")
                continue
            s = np.linspace(0.0, 1.0, 201)
            rows.append({
                "kind": "single", "method": "reference", "alpha": alpha, "N": M, "tol": None, "status": "ok",
                "stable": bool(sol.stable), "iterations": None, "residual": None, "wall_s": wall, "cpu_s": cpu,
                "kernel_s": None, "walls": walls,
                "shape_error": float(np.max(np.hypot(sol.x(s) - ref.x(s), sol.y(s) - ref.y(s)))),
                "clamp_error": abs(sol.clamp_curvature - ref.clamp_curvature),
                "tip_error": float(math.hypot(sol.tip_x - ref.tip_x, sol.tip_y - ref.tip_y)),
            })
            log(f"  single      reference alpha={alpha:g} M={M:4d}: {1e3 * wall:9.1f} ms shape {rows[-1]['shape_error']:.2e}")
    return rows


# ------------------------------------------------------------------------------------------- 2
def fold_errors(jumps, folds):
    """Relative error of each reference fold against the DER's snap of that kind: the LAST up jump
    (resp. down jump) within 1 % of the fold. At N = 100 the ramp also reports an extra up jump just
    below the DER fold (a continuity-test false positive: its landing state is still on the rest
    branch, and the real snap follows ~0.01 higher); taking the last one measures the DER fold, not
    that artefact. The nearest-jump error is kept as well ("nearest_error")."""
    out = {}
    for f in folds:
        direction = "up" if f.kind == "upper" else "down"
        cands = [j.alpha for j in jumps if j.direction == direction and abs(j.alpha - f.alpha) < 0.01 * f.alpha]
        if cands:
            a = cands[-1] if direction == "up" else cands[0]
            near = min(cands, key=lambda x: abs(x - f.alpha))
            out[f.kind] = {"alpha": a, "reference": f.alpha, "relative_error": abs(a - f.alpha) / f.alpha,
                           "nearest_error": abs(near - f.alpha) / f.alpha, "n_jumps": len(cands)}
    return out


def loops(Ns_by_method, fold_tol, repeats, folds, log):
    rows = []
    for method, Ns in Ns_by_method.items():
        for N in Ns:
            rp = RelaxParams(method=method)
            params = RampParams(path=LOOP_PATH, step=LOOP_STEP, fold_tol=fold_tol)
            reps = repeats if method == "preconditioned" else 1
            res, wall, cpu, walls = timed(lambda: run_ramp(N_WINDINGS, N, params, relax_params=rp), reps)
            fe = fold_errors(res.jumps, folds)
            row = {
                "kind": "loop", "method": method, "N": N, "fold_tol": fold_tol, "status": res.status,
                "message": res.message, "wall_s": wall, "cpu_s": cpu, "walls": walls, "ramp_wall_s": res.wall_s,
                "relaxations": res.relaxations, "iterations": res.iterations,
                "jumps": [(j.direction, j.alpha) for j in res.jumps], "folds": fe,
                "fold_error": max((v["relative_error"] for v in fe.values()), default=math.nan),
            }
            rows.append(row)
            log(f"  loop {method:>14s} N={N:4d}: {res.status} {wall:8.3f} s ({reps} runs) {res.relaxations} relax "
                f"{res.iterations} steps, jumps {[(d, round(a, 4)) for d, a in row['jumps']]}, fold err {row['fold_error']:.2e}")
    return rows


def reference_loops(folds_fine, log):
    rows = []
    for M in REF_NODES[1:]:
        t0 = time.perf_counter()
        br = compute_branch(N_WINDINGS, alpha_max=310.0, params=ReferenceParams(n_nodes=M))
        wall = time.perf_counter() - t0
        errs = []
        for f in folds_fine:
            c = [g.alpha for g in br.folds if g.kind == f.kind]
            errs.append(min(abs(a - f.alpha) / f.alpha for a in c) if c else math.nan)
        rows.append({"kind": "loop", "method": "reference", "N": M, "wall_s": wall, "fold_error": max(errs), "status": br.status})
        # (status "left_domain" = the continuation reached alpha_max = 310 and stopped: normal)
        log(f"  loop      reference M={M}: {wall:.2f} s fold err {max(errs):.2e}")
    return rows


def richardson_fold(folds, fold_tol, log, N0=100, method="preconditioned"):
    """Richardson from N0 and 2 N0 at localisation ``fold_tol`` (1e-7 = what `drod ramp --richardson`
    uses with the scenario default 1e-6: the extrapolation amplifies the localisation error by ~5/3)."""
    out = {}
    rp = RelaxParams(method=method)
    params = RampParams(path=LOOP_PATH, step=LOOP_STEP, fold_tol=fold_tol)
    t0 = time.perf_counter()
    coarse = run_ramp(N_WINDINGS, N0, params, relax_params=rp)
    fine = run_ramp(N_WINDINGS, 2 * N0, params, relax_params=rp)
    wall = time.perf_counter() - t0
    fc, ff = fold_errors(coarse.jumps, folds), fold_errors(fine.jumps, folds)
    for kind in fc:
        if kind in ff:
            a1, a2 = fc[kind]["alpha"], ff[kind]["alpha"]
            ar = (4.0 * a2 - a1) / 3.0  # second order: (2^2 alpha_2N - alpha_N) / (2^2 - 1)
            ref = fc[kind]["reference"]
            out[kind] = {"alpha_N": a1, "alpha_2N": a2, "richardson": ar, "reference": ref,
                         "error_N": abs(a1 - ref) / ref, "error_2N": abs(a2 - ref) / ref, "error_richardson": abs(ar - ref) / ref}
    log(f"  richardson N={N0},{2 * N0} ({wall:.2f} s): " + ", ".join(f"{k}: {v['error_richardson']:.2e}" for k, v in out.items()))
    return {"N": N0, "fold_tol": fold_tol, "wall_s": wall, "folds": out,
            "jumps_N": [(j.direction, j.alpha) for j in coarse.jumps],
            "jumps_2N": [(j.direction, j.alpha) for j in fine.jumps]}


# ------------------------------------------------------------------------------------------- 3
def throughput(repeats, log, N=100, method="preconditioned", batches=BATCHES):
    rows = []
    p = RelaxParams(method=method)
    for B in batches:
        probs = [RodProblem(N_WINDINGS, 50.0 + 100.0 * k / max(B - 1, 1), N) for k in range(B)]
        for threads in (1, 2):
            relax_batch(probs, params=p, threads=threads)
            _, wall, cpu, walls = timed(lambda: relax_batch(probs, params=p, threads=threads), repeats)
            rows.append({"rods": B, "threads": threads, "N": N, "method": method, "wall_s": wall, "cpu_s": cpu,
                         "rods_per_s": B / wall})
            log(f"  batch {method} B={B:4d} threads={threads}: {1e3 * wall:9.2f} ms (CPU {1e3 * cpu:9.2f} ms) {B / wall:9.0f} rods/s")
    return rows


# ------------------------------------------------------------------------------------------- 4
PEER_ALPHA = 100.0
PEER_N = [25, 50, 100, 200]
# DER runs the peer is compared with, timed in the same invocation (same machine load): the two fast
# methods at the loosest and the tightest tolerance of part 1 (tol 1e-4 already reaches the DER's
# discretisation error, see summary.md), N as in part 1.
PEER_DER_METHODS = ("preconditioned", "newton")
PEER_DER_TOLS = (1e-4, 1e-10)
# the DER calls take ~0.1-2 ms: a median of 15 costs ~2 s in all and steadies them on a shared machine
PEER_DER_REPEATS = 15
# A stiffer PyElastica series beside the issue's EA/EI = 1e6: 16x stiffer makes the extensibility part
# of the tip error (~1.5e-4 at 1e6, measured by the extensibility check, ~1/EA) ~1e-5, about the
# discretisation part at N = 100 (the N = 50 one is ~5e-5 and falls like h^2); dt shrinks 4x.
PEER_STIFF_EA_OVER_EI = 1.6e7
PEER_STIFF_N = [50, 100]


# The two DER calls the peer is compared with. "relax": one relaxation from the rest shape with the load
# applied at once (as in part 1; at alpha = 100 it lands on the rest-shape branch: same tip as the ramp).
# "relax_from_rest": the load ramped 0 -> alpha along the branch (drod's guaranteed rest-shape-branch
# call; like PyElastica's gravity ramp, so the like-for-like and the conservative comparison).
DER_CALLS = {"relax": relax, "relax_from_rest": relax_from_rest}


def der_tip_runs(alpha, Ns, log):
    """Tip error, CPU and wall time (median of PEER_DER_REPEATS) of DER equilibria from the rest shape, for
    each call of DER_CALLS, method of PEER_DER_METHODS, N of Ns and tol of PEER_DER_TOLS; plus the continuum
    solver at the Chebyshev sizes REF_NODES (3 repeats, for the chart)."""
    ref = equilibrium(N_WINDINGS, alpha)
    rows = []
    for call, fn in DER_CALLS.items():
        for method in PEER_DER_METHODS:
            for N in Ns:
                for tol in PEER_DER_TOLS:
                    p = RelaxParams(method=method, tol=tol)
                    fn(N_WINDINGS, alpha, N, params=p)  # warm (kernel load, workspace)
                    r, wall, cpu, walls = timed(lambda: fn(N_WINDINGS, alpha, N, params=p), PEER_DER_REPEATS)
                    rows.append({"call": call, "method": method, "alpha": alpha, "N": N, "tol": tol, "status": r.status,
                                 "converged": bool(r.converged), "iterations": r.iterations, "wall_s": wall, "cpu_s": cpu,
                                 "tip_error": float(math.hypot(r.tip_x - ref.tip_x, r.tip_y - ref.tip_y))})
                    log(f"  der {call:>15s} {method:>14s} N={N:4d} tol={tol:.0e}: {r.status} {r.iterations:4d} steps "
                        f"tip err {rows[-1]['tip_error']:.3e} CPU {1e3 * cpu:.3f} ms wall {1e3 * wall:.3f} ms")
    for M in REF_NODES:
        try:
            sol, wall, cpu, walls = timed(lambda: equilibrium(N_WINDINGS, alpha, params=ReferenceParams(n_nodes=M)), 3)
        except ValueError:  # too coarse: its fold lies below alpha
            continue
        rows.append({"call": "equilibrium", "method": "reference", "alpha": alpha, "N": M, "tol": None, "status": "ok",
                     "converged": True, "iterations": None, "wall_s": wall, "cpu_s": cpu,
                     "tip_error": float(math.hypot(sol.tip_x - ref.tip_x, sol.tip_y - ref.tip_y))})
    return rows


def equal_accuracy(err, der_rows, call, method="preconditioned", tol=min(PEER_DER_TOLS)):
    """DER cost of ``call`` at the tip error ``err``: (a) the ``method``/``tol`` curve (sorted by N; tip
    error ~ h^2 decreasing) interpolated linearly in log(time) vs log(error) between the two runs bracketing
    ``err`` (None outside the measured range: no extrapolation); (b) the cheapest converged run (CPU), any
    method / tol of that call, at least as accurate."""
    mine = [r for r in der_rows if r.get("call") == call and r["converged"]]
    curve = sorted((r for r in mine if r["method"] == method and r["tol"] == tol), key=lambda r: r["N"])
    interp = None
    for r0, r1 in zip(curve, curve[1:]):
        if r0["tip_error"] >= err >= r1["tip_error"]:
            w = math.log(r0["tip_error"] / err) / math.log(r0["tip_error"] / r1["tip_error"])
            interp = {"method": method, "tol": tol, "between_N": [r0["N"], r1["N"]],
                      **{k: math.exp((1 - w) * math.log(r0[k]) + w * math.log(r1[k])) for k in ("cpu_s", "wall_s")}}
            break
    ok = [r for r in mine if r["tip_error"] <= err]
    best = min(ok, key=lambda r: r["cpu_s"]) if ok else None
    return {"interpolated": interp,
            "cheapest_as_accurate": best and {k: best[k] for k in ("method", "N", "tol", "cpu_s", "wall_s", "tip_error")}}


def compare(r, der):
    """Equal-accuracy comparison of one PyElastica run with each DER call; ratios = PyElastica / DER."""
    out = {}
    for call in DER_CALLS:
        eq = equal_accuracy(r["tip_error"], der, call)
        i, c = eq["interpolated"], eq["cheapest_as_accurate"]
        out[call] = eq | {"ratio_cpu_interpolated": i and r["cpu_s"] / i["cpu_s"],
                          "ratio_wall_interpolated": i and r["wall_s"] / i["wall_s"],
                          "ratio_cpu_cheapest": c and r["cpu_s"] / c["cpu_s"],
                          "ratio_wall_cheapest": c and r["wall_s"] / c["wall_s"]}
    return out


def peers(Ns, alpha, log, repeats=3, issue5=True, extensibility=True, stiff_N=PEER_STIFF_N):
    """PyElastica at its best settings for each N, the issue-5 setup at N = 25 (``issue5``), DER runs
    timed alongside, and the ratios at equal tip accuracy. Returns the "peers" part of pareto.json."""
    if importlib.util.find_spec("elastica") is None:
        log("  pyelastica not installed (pip install -e '.[peers]'): peer skipped")
        return {"skipped": "pyelastica not installed"}
    sys.path.insert(0, str(Path(__file__).parent / "peers"))
    import dataclasses

    import pyelastica_scene as pe

    info = pe.machine_info()
    t0 = time.perf_counter()
    jit_s = pe.warm_up()
    ref = pe.reference_from_drod(int(N_WINDINGS), alpha)
    log(f"  pyelastica {info['pyelastica']}, numba JIT warm-up {jit_s:.1f} s (not charged), load {os.getloadavg()}")
    settings = pe.PyElasticaSettings()
    rows = pe.sweep(int(N_WINDINGS), alpha, Ns, repeats=repeats, settings=settings, reference=ref, log=log)
    old = None
    if issue5:
        log("  issue-5 setup (first-node clamp, physical rotational inertia, r = 0.015 sqrt(h)), N = 25, one run:")
        old = pe.sweep(int(N_WINDINGS), alpha, [25], repeats=1, settings=pe.ISSUE5_SETTINGS, reference=ref, log=log)[0]
    ext = None
    if extensibility and settings.ea_over_ei is not None:
        # error ~ 1/EA: the EA-part of the tip error is 4/3 of the change EA -> 4 EA
        N_ext = 50
        base = next((r for r in rows if r["N"] == N_ext), None)
        stiff = dataclasses.replace(settings, ea_over_ei=4 * settings.ea_over_ei)
        log(f"  extensibility check: N = {N_ext}, EA/EI = {stiff.ea_over_ei:g}, one run:")
        four = pe.sweep(int(N_WINDINGS), alpha, [N_ext], repeats=1, settings=stiff, reference=ref, log=log)[0]
        if base is None:
            base = pe.sweep(int(N_WINDINGS), alpha, [N_ext], repeats=1, settings=settings, reference=ref, log=log)[0]
        d = float(math.hypot(base["tip_x"] - four["tip_x"], base["tip_y"] - four["tip_y"]))
        ext = {"N": N_ext, "ea_over_ei": settings.ea_over_ei, "tip_change_ea_x4": d, "extensibility_error_estimate": 4.0 / 3.0 * d,
               "tip_error": base["tip_error"], "tip_error_ea_x4": four["tip_error"], "cpu_ea_x4_s": four["cpu_s"]}
        log(f"  -> tip moves by {d:.2e}: extensibility part of the tip error at EA/EI = {settings.ea_over_ei:g} ~ {4 * d / 3:.2e}")
    stiff = []
    if stiff_N:
        st = dataclasses.replace(settings, ea_over_ei=PEER_STIFF_EA_OVER_EI)
        log(f"  stiffer series EA/EI = {PEER_STIFF_EA_OVER_EI:g}, one run per N:")
        stiff = pe.sweep(int(N_WINDINGS), alpha, stiff_N, repeats=1, settings=st, reference=ref, log=log)
    log("  DER runs timed alongside:")
    der = der_tip_runs(alpha, N_LIST, log)
    for r in rows + ([old] if old else []) + stiff:
        r["equal_accuracy"] = compare(r, der)
        for call, e in r["equal_accuracy"].items():
            i, c = e["interpolated"], e["cheapest_as_accurate"]
            si = "-" if not i else f"{1e3 * i['cpu_s']:.3f} ms CPU -> {e['ratio_cpu_interpolated']:.0f}x"
            sc = "-" if not c else f"{c['method']} N={c['N']} tol={c['tol']:g} {1e3 * c['cpu_s']:.3f} ms -> {e['ratio_cpu_cheapest']:.0f}x"
            log(f"  pyelastica N={r['N']} ({r['settings']['clamp']}, EA/EI {r['settings']['ea_over_ei']}): tip err "
                f"{r['tip_error']:.2e}, CPU {r['cpu_s']:.2f} s; {call}: interpolated {si}; cheapest as accurate {sc}")
    info["loadavg_end"] = os.getloadavg()
    info["peer_wall_s"] = time.perf_counter() - t0
    return {"alpha": alpha, "n": N_WINDINGS, "machine": info, "jit_warmup_s": jit_s,
            "reference": {k: v for k, v in ref.items() if not callable(v)},
            "settings": dataclasses.asdict(settings), "settings_issue5": dataclasses.asdict(pe.ISSUE5_SETTINGS),
            "repeats": repeats, "rows": rows, "issue5": old, "stiff": stiff, "extensibility_check": ext, "der": der}


def peer_series(peer):
    """(tag, run) for every PyElastica run: the best-settings sweep, the issue-5 setup, the stiffer series."""
    return ([("best", r) for r in peer.get("rows") or []] + ([("issue 5", peer["issue5"])] if peer.get("issue5") else [])
            + [(f"best, EA/EI {r['settings']['ea_over_ei']:g}", r) for r in peer.get("stiff") or []])


def peer_headline(peer):
    keys = ("N", "status", "tip_error", "shape_error", "cpu_s", "wall_s", "steps", "dt", "repeats", "equal_accuracy")
    if not peer.get("rows"):
        return {"skipped": peer.get("skipped")}
    return {"pyelastica": [{"setup": tag} | {k: r.get(k) for k in keys} for tag, r in peer_series(peer)]}


# ------------------------------------------------------------------------------------------- plot
COLORS = {"viscous": "C0", "kinetic": "C1", "preconditioned": "C2", "newton": "C3", "reference": "k"}


def plot(data, out_png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    single, loop_rows, peer = data["single"], data["loops"], data.get("peers", {})
    fig, axes = plt.subplots(2, 2, figsize=(14, 10))
    axes = axes.ravel()
    for ax, alpha in zip(axes[:2], (100.0, 175.0)):
        for method, c in COLORS.items():
            rs = [r for r in single if r["method"] == method and r["alpha"] == alpha and r["status"] in ("converged", "ok")]
            if method != "reference":
                rs = [r for r in rs if r["tol"] == min(TOLS)]
            rs.sort(key=lambda r: r["N"])
            if rs:
                ax.loglog([r["wall_s"] for r in rs], [r["shape_error"] for r in rs], "o-", color=c, label=method)
                for r in rs:
                    ax.annotate(str(r["N"]), (r["wall_s"], r["shape_error"]), fontsize=6, color=c)
        ax.set_xlabel("wall time per equilibrium [s]")
        ax.set_ylabel("shape error max |x_k - x(s_k)| [L]")
        ax.set_title(f"n = 2, alpha = {alpha:g} (labels: N or Chebyshev M; tol 1e-10)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    ax = axes[2]
    for method, c in COLORS.items():
        rs = sorted([r for r in loop_rows if r["method"] == method and np.isfinite(r.get("fold_error", np.nan))], key=lambda r: r["N"])
        if rs:
            ax.loglog([r["wall_s"] for r in rs], [r["fold_error"] for r in rs], "o-", color=c, label=method)
            for r in rs:
                ax.annotate(str(r["N"]), (r["wall_s"], r["fold_error"]), fontsize=6, color=c)
    ax.set_xlabel("wall time of the loop 0 -> 300 -> 0 [s]")
    ax.set_ylabel("max relative fold-alpha error")
    ax.set_title("n = 2 hysteresis loop")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    # tip error vs CPU time, alpha = 100: the DER runs timed with the peer (same load), the continuum
    # solver (part 1) and PyElastica
    ax = axes[3]
    alpha = peer.get("alpha", PEER_ALPHA)
    der = peer.get("der") or [r | {"converged": r["status"] == "converged", "call": "relax"} for r in single
                              if r["alpha"] == alpha and r["method"] in PEER_DER_METHODS]
    for call, style in (("relax", "o-"), ("relax_from_rest", "^--")):
        for method in PEER_DER_METHODS:
            rs = sorted((r for r in der if r.get("call") == call and r["method"] == method and r["tol"] == min(TOLS)
                         and r["converged"]), key=lambda r: r["N"])
            if rs:
                ax.loglog([r["cpu_s"] for r in rs], [r["tip_error"] for r in rs], style, color=COLORS[method],
                          mfc="none" if call != "relax" else None, label=f"drod {method}, {call}()")
                for r in rs:
                    ax.annotate(str(r["N"]), (r["cpu_s"], r["tip_error"]), fontsize=6, color=COLORS[method])
    rs = sorted((r for r in (der if peer.get("der") else single) if r["alpha"] == alpha and r["method"] == "reference"),
                key=lambda r: r["N"])
    if rs:
        ax.loglog([r["cpu_s"] for r in rs], [r["tip_error"] for r in rs], "o-", color="k", label="drod reference (Chebyshev M)")
        for r in rs:
            ax.annotate(str(r["N"]), (r["cpu_s"], r["tip_error"]), fontsize=6, color="k")
    if peer.get("rows"):
        rs = sorted(peer["rows"], key=lambda r: r["N"])
        ax.loglog([r["cpu_s"] for r in rs], [r["tip_error"] for r in rs], "s-", color="C4", label="PyElastica, best settings")
        for r in rs:
            ax.annotate(str(r["N"]), (r["cpu_s"], r["tip_error"]), fontsize=6, color="C4")
        rs = sorted(peer.get("stiff") or [], key=lambda r: r["N"])
        if rs:
            ax.loglog([r["cpu_s"] for r in rs], [r["tip_error"] for r in rs], "s--", color="C4", mfc="none",
                      label=f"PyElastica, best but EA/EI = {rs[0]['settings']['ea_over_ei']:g}")
            for r in rs:
                ax.annotate(str(r["N"]), (r["cpu_s"], r["tip_error"]), fontsize=6, color="C4")
        if peer.get("issue5"):
            r = peer["issue5"]
            ax.loglog([r["cpu_s"]], [r["tip_error"]], "x", color="C4", ms=8, label="PyElastica, issue-5 setup")
            ax.annotate(str(r["N"]), (r["cpu_s"], r["tip_error"]), fontsize=6, color="C4")
        title = f"n = 2, alpha = {alpha:g}: tip error vs CPU time (labels: N; drod tol 1e-10)"
    else:
        title = f"n = 2, alpha = {alpha:g}: tip error vs CPU time (PyElastica: {peer.get('skipped', 'not run')})"
    ax.set_xlabel("CPU time per equilibrium from the rest shape [s]")
    ax.set_ylabel("tip error |x(1) - x_ref(1)| [L]")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="results/pareto")
    ap.add_argument("--fold-tol", type=float, default=1e-4)
    ap.add_argument("--quick", action="store_true", help="N <= 100, one tolerance, no peers (smoke run)")
    ap.add_argument("--no-peers", action="store_true")
    ap.add_argument("--peer-only", action="store_true",
                    help="run part 4 (PyElastica) alone and merge it into the existing <out>/pareto.json")
    ap.add_argument("--peer-N", type=int, nargs="*", default=PEER_N)
    ap.add_argument("--peer-repeats", type=int, default=3, help="PyElastica runs per N (median); ~9 s CPU each at N = 100")
    ap.add_argument("--no-issue5", action="store_true", help="skip the issue-5 PyElastica setup (N = 25, ~8 s CPU)")
    ap.add_argument("--peer-stiff-N", type=int, nargs="*", default=PEER_STIFF_N,
                    help=f"N of the EA/EI = {PEER_STIFF_EA_OVER_EI:g} series (one run each; ~40 s CPU at N = 100); none: skip")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = []

    def log(s):
        print(s, flush=True)
        lines.append(s)

    if args.peer_only:
        src = out / "pareto.json"
        if not src.exists():
            sys.exit(f"--peer-only needs an existing {src} (run the whole benchmark once first)")
        data = json.loads(src.read_text())
        log(f"== peers only (merged into {src})")
        relax(N_WINDINGS, 10.0, 20)  # load kernels outside the timings
        peer = peers(args.peer_N, PEER_ALPHA, log, repeats=args.peer_repeats, issue5=not args.no_issue5, stiff_N=args.peer_stiff_N)
        if "skipped" in peer:
            log(f"  nothing merged: {src} and the chart are left as they were")
            return
        data["peers"] = peer
        data["headline"]["peer"] = peer_headline(peer)
        write_outputs(data, out)
        return

    Ns = N_LIST[:3] if args.quick else N_LIST
    tols = TOLS[-1:] if args.quick else TOLS
    info = machine()
    log(f"machine: {info}")
    relax(N_WINDINGS, 10.0, 20)  # load kernels outside the timings
    for m in METHODS:
        relax(N_WINDINGS, 10.0, 20, params=RelaxParams(method=m))

    t_start = time.perf_counter()
    log("== single equilibria")
    single = single_equilibria([100.0, 175.0], Ns, tols, args.repeats, log)
    log("== reference folds")
    t0 = time.perf_counter()
    branch = compute_branch(N_WINDINGS, alpha_max=310.0)
    ref_branch_s = time.perf_counter() - t0
    folds = list(branch.folds)
    log(f"  reference folds {[(f.kind, f.alpha) for f in folds]} ({ref_branch_s:.2f} s)")
    log("== hysteresis loops")
    slow_Ns = [N for N in Ns if N <= 100]
    loop_rows = loops({"preconditioned": Ns, "newton": slow_Ns, "kinetic": slow_Ns, "viscous": slow_Ns}, args.fold_tol, args.repeats, folds, log)
    loop_rows += reference_loops(folds, log)
    rich = [richardson_fold(folds, ft, log) for ft in (1e-5, 1e-7)]
    log("== batch throughput")
    batch = throughput(args.repeats, log) + throughput(args.repeats, log, method="viscous", batches=[1, 4, 16, 64])
    log("== peers")
    peer = ({"skipped": "--quick/--no-peers"} if (args.quick or args.no_peers)
            else peers(args.peer_N, PEER_ALPHA, log, repeats=args.peer_repeats, issue5=not args.no_issue5, stiff_N=args.peer_stiff_N))

    # ---------------------------------------------------------------- headline numbers
    def pick(rows, **kw):
        return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]

    head = {}
    loop100 = pick(loop_rows, method="preconditioned", N=100)[0]
    head["loop_N100_wall_s"] = loop100["wall_s"]
    head["loop_N100_cpu_s"] = loop100["cpu_s"]
    head["loop_N100_fold_error"] = loop100["fold_error"]
    head["loop_N100_folds"] = loop100["folds"]
    vloop = pick(loop_rows, method="viscous", N=100)
    head["loop_N100_viscous_wall_s"] = vloop[0]["wall_s"] if vloop else None
    ratios = {}
    for alpha in (100.0, 175.0):
        for N in [N for N in Ns if N >= 100]:
            pc = pick(single, method="preconditioned", alpha=alpha, N=N, tol=min(tols))[0]
            nt = pick(single, method="newton", alpha=alpha, N=N, tol=min(tols))[0]
            vi = pick(single, method="viscous", alpha=alpha, N=N, tol=min(tols))[0]
            ratios[f"alpha={alpha:g},N={N}"] = {
                "preconditioned_over_newton_wall": pc["wall_s"] / nt["wall_s"],
                "preconditioned_over_newton_kernel": pc["kernel_s"] / nt["kernel_s"],
                "preconditioned_over_newton_cpu": pc["cpu_s"] / nt["cpu_s"],
                "viscous_over_preconditioned_wall": vi["wall_s"] / pc["wall_s"],
                "viscous_over_preconditioned_kernel": vi["kernel_s"] / pc["kernel_s"],
                "residual": {"preconditioned": pc["residual"], "newton": nt["residual"]},
                "steps": {"preconditioned": pc["iterations"], "newton": nt["iterations"], "viscous": vi["iterations"]},
            }
    head["per_equilibrium_ratios"] = ratios
    head["richardson"] = rich
    loop_exp = {m: fit_exponent([r["N"] for r in pick(loop_rows, method=m)], [r["wall_s"] for r in pick(loop_rows, method=m)])
                for m in ("preconditioned", "viscous") if len(pick(loop_rows, method=m)) > 1}
    eq_exp = {m: fit_exponent(Ns, [pick(single, method=m, alpha=100.0, N=N, tol=min(tols))[0]["wall_s"] for N in Ns]) for m in METHODS}
    head["exponents"] = {"loop_wall_vs_N": loop_exp, "equilibrium_wall_vs_N_alpha100": eq_exp}
    head["peer"] = peer_headline(peer)
    info["loadavg_end"] = os.getloadavg()
    info["bench_wall_s"] = time.perf_counter() - t_start
    data = {"machine": info, "single": single, "loops": loop_rows, "richardson": rich, "batch": batch, "peers": peer,
            "headline": head, "reference_branch_s": ref_branch_s, "reference_folds": [(f.kind, f.alpha) for f in folds]}
    write_outputs(data, out)


SUMMARY_BEGIN = "<!-- peer: generated by tools/bench_pareto.py (part 4); edits inside are overwritten -->"
SUMMARY_END = "<!-- /peer -->"
TARGET_ROW = "| >= 10x faster than PyElastica"


def _ratios(peer, call, kind="interpolated"):
    """CPU ratios PyElastica / DER(call) over the best-settings sweep (None where not measurable)."""
    return [r["equal_accuracy"][call][f"ratio_cpu_{kind}"] for r in sorted(peer["rows"], key=lambda r: r["N"])]


def peer_summary(peer):
    L = ["## PyElastica peer at its best settings (issue 13)", ""]
    if not peer.get("rows"):
        return L + [f"Not run: {peer.get('skipped', 'not run')}."]
    rows = sorted(peer["rows"], key=lambda r: r["N"])
    st = peer["settings"]
    L += ["Reproduce: `python tools/bench_pareto.py --peer-only` (re-runs only this part, " f"{peer['machine']['peer_wall_s']:.0f} s wall here, "
          "and merges it into `pareto.json`, `pareto.png`, `tables.md` and this section); the scene and every setting, with "
          "its reason, are in `tools/peers/pyelastica_scene.py` (`PyElasticaSettings`). Same scene as drod: n = 2, "
          f"alpha = {peer['alpha']:g}, clamped at s = 0, relaxed from the rest shape; tip error against `drod.equilibrium`.", "",
          f"Settings: clamp at the midpoint of the first element (element 0 centred on s = 0 and held rigid, h = 1/(N - 1/2)), "
          f"EA/EI = {st['ea_over_ei']:g}, rotational inertia inflated to {st['rotational_inertia_scale']:g} rho A h^2 per length "
          f"(the smallest value at which the measured PositionVerlet limit reaches the axial-wave limit), uniform damping "
          f"2 sqrt(alpha) = {rows[0]['material']['damping']:g}, gravity ramped 0 -> alpha over {st['ramp_time']:g}, static when "
          f"|v_tip| < {st['tip_speed_tol']:g}, dt = {st['dt_safety']:g} x the measured stability limit.", ""]
    L += peer_table(peer)
    L += ["", "Findings (all from this run):", ""]
    L.append(f"- PyElastica's tip error at N = {', '.join(str(r['N']) for r in rows)}: "
             + ", ".join(f"{r['tip_error']:.2e}" for r in rows) + "; CPU " + ", ".join(f"{r['cpu_s']:.1f}" for r in rows)
             + " s (wall " + ", ".join(f"{r['wall_s']:.1f}" for r in rows) + " s).")
    ext = peer.get("extensibility_check")
    if ext:
        L.append(f"- Extensibility floor: at N = {ext['N']}, EA/EI x 4 moves the tip by {ext['tip_change_ea_x4']:.2e}, so the "
                 f"EA/EI = {ext['ea_over_ei']:g} part of the tip error is ~{ext['extensibility_error_estimate']:.1e} (error ~ 1/EA). "
                 "With EA/EI fixed at the issue's value the PyElastica curve therefore flattens at about that level however fine "
                 "the mesh; going lower needs a stiffer EA, whose time step shrinks like 1/sqrt(EA) (stiffer series below).")
    for call, what in (("relax_from_rest", "drod.relax_from_rest (load ramped along the branch, like PyElastica's gravity ramp)"),
                       ("relax", "drod.relax (one relaxation from the rest shape, load at once; same branch and tip here)")):
        ri, rc = _ratios(peer, call), _ratios(peer, call, "cheapest")
        L.append(f"- Against {what}: PyElastica CPU time / drod CPU time at equal tip accuracy = "
                 + ", ".join(f"{_ratio(x)}x" for x in ri) + " (interpolated preconditioned tol 1e-10 curve) and "
                 + ", ".join(f"{_ratio(x)}x" for x in rc) + " (cheapest run at least as accurate) at N = "
                 + ", ".join(str(r["N"]) for r in rows) + ".")
    der = peer["der"]
    d0 = [r for r in der if r.get("call") == "relax" and r["method"] == "preconditioned" and r["tol"] == min(PEER_DER_TOLS)
          and r["N"] == rows[0]["N"]]
    every = [v for _, r in peer_series(peer) for e in r["equal_accuracy"].values() for k, v in e.items()
             if k.startswith("ratio_") and v is not None]
    if d0:
        L.append(f"- Where the peer wins: accuracy per element. At N = {rows[0]['N']} PyElastica's tip error is {rows[0]['tip_error']:.2e}, "
                 f"the DER's {d0[0]['tip_error']:.2e} ({d0[0]['tip_error'] / rows[0]['tip_error']:.2g}x larger): the Cosserat "
                 "discretisation with the cell-centred clamp has a much smaller error constant for the tip (it also carries "
                 "more unknowns per element: 3 positions per node, a director per element)."
                 + (" Per unit of CPU or wall time it wins nowhere on this chart (every ratio above is > 1)."
                    if every and min(every) > 1 else ""))
    span = {call: [r["cpu_s"] for r in der if r.get("call") == call and r["converged"]] for call in DER_CALLS}
    L.append("- The drod CPU times are " + " and ".join(f"{_ms(min(v))}-{_ms(max(v))} ms per {call}()" for call, v in span.items() if v)
             + f" over N = {min(N_LIST)}..{max(N_LIST)}: they grow far slower than N, so the ratios grow with the PyElastica time; the "
             "spread between the interpolated and the cheapest figure is timing jitter of millisecond calls on a shared machine.")
    for r in peer.get("stiff") or []:
        e = r["equal_accuracy"]["relax_from_rest"]
        L.append(f"- Stiffer series (EA/EI = {r['settings']['ea_over_ei']:g}, else the same), N = {r['N']}: tip error "
                 f"{r['tip_error']:.2e} in {r['cpu_s']:.1f} s CPU ({r['wall_s']:.1f} s wall), dt {r['dt']:.2e}; "
                 f"drod relax_from_rest at equal accuracy: {_ratio(e['ratio_cpu_interpolated'])}x (interpolated), "
                 f"{_ratio(e['ratio_cpu_cheapest'])}x (cheapest as accurate) in CPU.")
    if peer.get("issue5"):
        o = peer["issue5"]
        L.append(f"- Issue-5 setup for comparison (first-node clamp, physical rotational inertia, r = 0.015 sqrt(h)), N = {o['N']}: "
                 f"tip error {o['tip_error']:.2e} in {o['cpu_s']:.1f} s CPU ({o['wall_s']:.1f} s wall, dt {o['dt']:.2e}), against "
                 f"{rows[0]['tip_error']:.2e} in {rows[0]['cpu_s']:.1f} s with the best settings at the same N.")
    wc = [r["wall_s"] / r["cpu_s"] for r in rows]
    L.append(f"- Load: PyElastica's wall / CPU time was {min(wc):.2g} - {max(wc):.2g} in this run (the 2 cores were shared); "
             "the CPU ratios are the comparison, the wall ratios mostly measure the load.")
    L.append("- Times exclude numba's JIT warm-up and the dt bisection (a one-off tuning per N, listed above); "
             "including the bisection would raise the PyElastica side by that much.")
    return L


def peer_target_row(peer):
    rows = sorted(peer.get("rows") or [], key=lambda r: r["N"])
    if not rows:
        return None
    r = next((r for r in rows if r["N"] == 100), rows[-1])
    txt = (f"PyElastica at its best settings (midpoint clamp, EA/EI 1e6, inflated rotational inertia, gravity ramp), N = {r['N']}: "
           f"tip error {r['tip_error']:.2e} in {r['cpu_s']:.1f} s CPU ({r['wall_s']:.1f} s wall).")
    for call in ("relax_from_rest", "relax"):
        e = r["equal_accuracy"][call]
        i, c = e["interpolated"], e["cheapest_as_accurate"]
        if i:
            txt += f" drod {call}() at that tip error (interpolated): {_ms(i['cpu_s'])} ms CPU -> **{_ratio(e['ratio_cpu_interpolated'])}x**"
        if c:
            txt += (f" (cheapest as accurate: {c['method']} N = {c['N']}, {c['tip_error']:.1e}, {_ms(c['cpu_s'])} ms -> "
                    f"{_ratio(e['ratio_cpu_cheapest'])}x CPU, {_ratio(e['ratio_wall_cheapest'])}x wall).")
    allr = [x for call in DER_CALLS for x in _ratios(peer, call) + _ratios(peer, call, "cheapest") if x]
    if allr:
        txt += f" Over N = {rows[0]['N']}..{rows[-1]['N']}: {_ratio(min(allr))}x - {_ratio(max(allr))}x (section below)"
    met = "yes" if allr and min(allr) >= 10 else "no"
    return f"{TARGET_ROW} at the same tip accuracy | {txt} | {met} |"


def update_summary(path, data):
    """Regenerate the peer section (between SUMMARY_BEGIN/END) and the PyElastica target row of summary.md;
    the rest of the file is hand-written and left alone."""
    peer = data.get("peers", {})
    text = path.read_text() if path.exists() else "# Speed against accuracy: summary\n"
    block = "\n".join([SUMMARY_BEGIN, *peer_summary(peer), SUMMARY_END])
    if SUMMARY_BEGIN in text and SUMMARY_END in text:
        a, b = text.index(SUMMARY_BEGIN), text.index(SUMMARY_END) + len(SUMMARY_END)
        text = text[:a] + block + text[b:]
    elif "\n## Pareto chart" in text:
        a = text.index("\n## Pareto chart") + 1
        text = text[:a] + block + "\n\n" + text[a:]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    row = peer_target_row(peer)
    if row:
        text = "\n".join(row if ln.startswith(TARGET_ROW) else ln for ln in text.split("\n"))
    path.write_text(text)


def write_outputs(data, out):
    (out / "pareto.json").write_text(json.dumps(data, indent=1, default=float))
    plot(data, out / "pareto.png")
    (out / "tables.md").write_text(tables_md(data))
    update_summary(out / "summary.md", data)
    print(tables_md(data))


def tables_md(d) -> str:
    L = ["# drod Pareto benchmark tables", "", f"Machine: {d['machine']}", ""]
    L += ["## Single equilibria (n = 2, from rest; wall = median whole relax() call)", "",
          "| method | alpha | N | tol | status | steps | wall [ms] | CPU [ms] | kernel [ms] | shape err | clamp err | tip err |",
          "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in d["single"]:
        k = "" if r["kernel_s"] is None else f"{1e3 * r['kernel_s']:.3f}"
        L.append(f"| {r['method']} | {r['alpha']:g} | {r['N']} | {r['tol'] if r['tol'] is not None else '-'} | {r['status']} | "
                 f"{r['iterations'] if r['iterations'] is not None else '-'} | {1e3 * r['wall_s']:.3f} | {1e3 * r['cpu_s']:.3f} | {k} | {r['shape_error']:.2e} | "
                 f"{r['clamp_error']:.2e} | {r['tip_error']:.2e} |")
    L += ["", "## Hysteresis loop n = 2, 0 -> 300 -> 0 (reference: compute_branch, N = Chebyshev M)", "",
          "| method | N | status | wall [s] | CPU [s] | relaxations | steps | max fold rel err | jumps |", "|---|---:|---|---:|---:|---:|---:|---:|---|"]
    for r in d["loops"]:
        cpu = f"{r['cpu_s']:.3f}" if "cpu_s" in r else "-"
        L.append(f"| {r['method']} | {r['N']} | {r['status']} | {r['wall_s']:.3f} | {cpu} | {r.get('relaxations', '-')} | {r.get('iterations', '-')} | "
                 f"{r['fold_error']:.2e} | {' '.join(f'{a}@{b:.4f}' for a, b in r.get('jumps', []))} |")
    L += ["", "## Batch throughput (N = 100, full relaxations from rest, alpha 50..150)", "",
          "| method | rods | threads | wall [ms] | CPU [ms] | rods/s (wall) |", "|---|---:|---:|---:|---:|---:|"]
    for r in d["batch"]:
        L.append(f"| {r['method']} | {r['rods']} | {r['threads']} | {1e3 * r['wall_s']:.2f} | {1e3 * r['cpu_s']:.2f} | {r['rods_per_s']:.0f} |")
    L += ["", "## Peer: PyElastica (n = 2, alpha = 100, from the rest shape; tip error against drod.equilibrium)", ""]
    L += peer_table(d.get("peers", {}))
    L += ["", "## Headline", "", "```", json.dumps(d["headline"], indent=1, default=float), "```", ""]
    return "\n".join(L)


def _ms(x):
    return "-" if x is None else f"{1e3 * x:.3f}"


def _ratio(x):
    return "-" if x is None else (f"{x:.3g}" if x < 100 else f"{x:,.0f}")


def peer_table(peer):
    if not peer.get("rows"):
        return [f"PyElastica skipped: {peer.get('skipped', 'not run')}"]
    series = peer_series(peer)
    L = ["| PyElastica setup | N | status | tip err | shape err | steps | dt | CPU [s] | wall [s] | runs |",
         "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for tag, r in series:
        L.append(f"| {tag} | {r['N']} | {r['status']} | {r['tip_error']:.2e} | {r['shape_error']:.2e} | {r['steps']} | {r['dt']:.2e} | "
                 f"{r['cpu_s']:.2f} | {r['wall_s']:.2f} | {r['repeats']} |")
    L += ["", "Equal tip accuracy (ratio = PyElastica time / drod time). Interpolated: the drod preconditioned tol 1e-10 "
          "curve in log time vs log error at PyElastica's error; cheapest: the cheapest drod run (preconditioned or newton, "
          "tol 1e-4 or 1e-10, N = 25..400) at least as accurate.", "",
          "| PyElastica setup | N | tip err | drod call | interpolated CPU [ms] | CPU ratio | wall ratio | cheapest as accurate | "
          "its CPU [ms] | CPU ratio | wall ratio |", "|---|---:|---:|---|---:|---:|---:|---|---:|---:|---:|"]
    for tag, r in series:
        for call, e in r["equal_accuracy"].items():
            i, c = e["interpolated"], e["cheapest_as_accurate"]
            cheap = "-" if not c else f"{c['method']} N={c['N']} tol={c['tol']:g} ({c['tip_error']:.1e})"
            L.append(f"| {tag} | {r['N']} | {r['tip_error']:.2e} | {call} | {_ms(i and i['cpu_s'])} | {_ratio(e['ratio_cpu_interpolated'])} | "
                     f"{_ratio(e['ratio_wall_interpolated'])} | {cheap} | {_ms(c and c['cpu_s'])} | {_ratio(e['ratio_cpu_cheapest'])} | "
                     f"{_ratio(e['ratio_wall_cheapest'])} |")
    m = peer["machine"]
    search = ", ".join(f"{t} N={r['N']}: {r['dt_search']['cpu_seconds']:.1f} s" for t, r in series)
    L += ["", f"Peer run machine: {m['platform']}, {m['cpu_count']} CPUs (shared), PyElastica {m['pyelastica']}, numpy {m['numpy']}; "
          f"1/5/15-min load average {tuple(round(x, 2) for x in m['loadavg_at_start'])} at start, "
          f"{tuple(round(x, 2) for x in m['loadavg_end'])} at end; whole peer part {m['peer_wall_s']:.0f} s wall. "
          f"PyElastica times: build + relaxation, median of the runs (numba JIT and the dt bisection excluded; "
          f"dt bisection CPU {search}). drod: median of {PEER_DER_REPEATS} calls timed in the same invocation."]
    return L


if __name__ == "__main__":
    main()
