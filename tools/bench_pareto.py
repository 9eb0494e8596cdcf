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
4. Peer (tools/peers/pyelastica_bench.py): PyElastica at its best settings (tools/peers/pyelastica_scene.py,
   optional extra `peers`),
   same scene, n = 2, alpha = 100, N = --peer-N: tip error against drod.equilibrium, CPU and wall
   time (median of --peer-repeats), a curve on the chart; also the issue-5 setup (N = 25), a check
   of its extensibility error (EA x 4) and a stiffer series (EA/EI = 1.6e7). Ratios at equal tip
   accuracy against DER runs timed in the same invocation (relax() and relax_from_rest(),
   preconditioned / newton, N = 25..400, tol 1e-4 and 1e-10): the interpolated DER curve and the
   cheapest DER run at least as accurate. Skipped (and said so) when pyelastica is not installed.

Writes results/pareto/pareto.json, pareto.png, tables.md and prints the tables; the generated peer
section of summary.md is the report step, `python tools/peers/pyelastica_bench.py report` (run
after this by default; --no-report skips it).
Usage: python tools/bench_pareto.py [--repeats 3] [--out results/pareto] [--quick] [--no-peers] [--no-report]
       python tools/peers/pyelastica_bench.py run   # re-run part 4 alone, merged into the existing
                                                    # pareto.json; chart, tables, summary regenerated
       (--peer-only here does the same)
"""

from __future__ import annotations

import argparse
from importlib.metadata import version  # Warp's version: only drod's kernel modules import warp
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from drod import (RampParams, ReferenceParams, RelaxParams, RodModel, RodProblem, compute_branch, equilibrium, relax,
                  relax_batch, run_ramp)


def _peer():
    """tools/peers/pyelastica_bench.py (part 4), imported when first needed: it imports this module's
    helpers, so a module-level import here would be circular."""
    sys.path.insert(0, str(Path(__file__).resolve().parent / "peers"))
    import pyelastica_bench

    return pyelastica_bench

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
        "warp": version("warp-lang"),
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
    pb = _peer()
    alpha = peer.get("alpha", pb.PEER_ALPHA)
    der = peer.get("der") or [r | {"converged": r["status"] == "converged", "call": "relax"} for r in single
                              if r["alpha"] == alpha and r["method"] in pb.PEER_DER_METHODS]
    for call, style in (("relax", "o-"), ("relax_from_rest", "^--")):
        for method in pb.PEER_DER_METHODS:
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
    pb = _peer()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="results/pareto")
    ap.add_argument("--fold-tol", type=float, default=1e-4)
    ap.add_argument("--quick", action="store_true", help="N <= 100, one tolerance, no peers (smoke run)")
    ap.add_argument("--no-peers", action="store_true")
    ap.add_argument("--peer-only", action="store_true",
                    help="run part 4 (PyElastica) alone and merge it into the existing <out>/pareto.json "
                         "(= tools/peers/pyelastica_bench.py run)")
    ap.add_argument("--no-report", action="store_true", help="leave summary.md alone (the report step)")
    ap.add_argument("--peer-N", type=int, nargs="*", default=pb.PEER_N)
    ap.add_argument("--peer-repeats", type=int, default=3, help="PyElastica runs per N (median); ~9 s CPU each at N = 100")
    ap.add_argument("--no-issue5", action="store_true", help="skip the issue-5 PyElastica setup (N = 25, ~8 s CPU)")
    ap.add_argument("--peer-stiff-N", type=int, nargs="*", default=pb.PEER_STIFF_N,
                    help=f"N of the EA/EI = {pb.PEER_STIFF_EA_OVER_EI:g} series (one run each; ~40 s CPU at N = 100); none: skip")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = []

    def log(s):
        print(s, flush=True)
        lines.append(s)

    if args.peer_only:
        argv_peer = ["--out", str(out), "--peer-repeats", str(args.peer_repeats), "--peer-N", *map(str, args.peer_N),
                     "--peer-stiff-N", *map(str, args.peer_stiff_N)] + (["--no-issue5"] if args.no_issue5 else [])
        pb.run(argv_peer)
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
            else pb.peers(args.peer_N, pb.PEER_ALPHA, log, repeats=args.peer_repeats, issue5=not args.no_issue5, stiff_N=args.peer_stiff_N))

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
    head["peer"] = pb.peer_headline(peer)
    info["loadavg_end"] = os.getloadavg()
    info["bench_wall_s"] = time.perf_counter() - t_start
    data = {"machine": info, "single": single, "loops": loop_rows, "richardson": rich, "batch": batch, "peers": peer,
            "headline": head, "reference_branch_s": ref_branch_s, "reference_folds": [(f.kind, f.alpha) for f in folds]}
    write_outputs(data, out)
    if not args.no_report:
        pb.report(["--out", str(out)])


def write_outputs(data, out):
    (out / "pareto.json").write_text(json.dumps(data, indent=1, default=float))
    plot(data, out / "pareto.png")
    (out / "tables.md").write_text(tables_md(data))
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
    L += _peer().peer_table(d.get("peers", {}))
    L += ["", "## Headline", "", "```", json.dumps(d["headline"], indent=1, default=float), "```", ""]
    return "\n".join(L)



if __name__ == "__main__":
    main()
