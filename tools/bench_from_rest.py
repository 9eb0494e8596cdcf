"""Benchmark: `drod relax` (relax_from_rest: the equilibrium on the branch connected to the rest
shape, checked) against ONE direct relaxation from the rest shape (relax(): the load applied at
once, nothing checked), in the same process, interleaved.

For each case (n, alpha, N) and each of --repeats rounds, every call is timed --calls times in
turn (direct, drod relax, the CLI's run() with its output discarded, and the fallback ramp run_ramp
on (0, alpha) in steps of 50); a round's figure is the median per call, and the table gives the
median over rounds of CPU time (process_time) and wall time, and of the per-round CPU ratios. The
equilibria are checked against the ramp (max edge-angle difference) and the path's load steps
reported.

Writes results/relax/from_rest.json and results/relax/from_rest.md and prints the markdown.
Usage: python tools/bench_from_rest.py [--repeats 5] [--calls 40] [--out results/relax]
"""

from __future__ import annotations

import argparse
from importlib.metadata import version  # Warp's version: only drod's kernel modules import warp
import contextlib
import io
import json
import os
import platform
import statistics
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from drod.cli import relax as cli_relax
from drod.der import RodProblem, relax
from drod.der.relax import follow_batch
from drod.ramp import RampParams, relax_from_rest, run_ramp

CASES = [(2.0, 50.0, 100), (2.0, 100.0, 100), (2.0, 150.0, 100), (2.0, 170.0, 100), (2.0, 100.0, 400),
         (3.0, 250.0, 100), (5.0, 600.0, 100), (7.1, 1000.0, 200)]


def _cli_args(n, alpha, N):
    return SimpleNamespace(n=n, alpha=alpha, segments=N, method="preconditioned", tol=None, max_iterations=None,
                           alpha_step=None, allow_coarse=False, json=False)


def _timed(fn, calls):
    cpu, wall = [], []
    for _ in range(calls):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu), statistics.median(wall)


def bench_case(n, alpha, N, repeats, calls):
    args = _cli_args(n, alpha, N)
    sink = io.StringIO()

    def cli():
        sink.seek(0)
        with contextlib.redirect_stdout(sink):
            assert cli_relax.run(args) == 0

    fns = {"direct": lambda: relax(n, alpha, N), "drod_relax": lambda: relax_from_rest(n, alpha, N), "cli": cli,
           "ramp": lambda: run_ramp(n, N, RampParams(path=(0.0, alpha), step=50.0))}
    for fn in fns.values():
        fn()  # warm: kernels loaded, workspaces and recorded launches cached
    rounds = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            rounds[k].append(_timed(fn, calls if k != "ramp" else max(3, calls // 10)))
    med = {k: (statistics.median(c for c, _ in v), statistics.median(w for _, w in v)) for k, v in rounds.items()}
    ratio = {k: statistics.median(rounds[k][i][0] / rounds["direct"][i][0] for i in range(repeats))
             for k in ("drod_relax", "cli", "ramp")}
    d, r = relax(n, alpha, N), relax_from_rest(n, alpha, N)
    ramp = run_ramp(n, N, RampParams(path=(0.0, alpha), step=10.0)).last_result
    f = follow_batch([RodProblem(n, alpha, N)])[0]
    return {
        "n": n, "alpha": alpha, "N": N,
        "cpu_ms": {k: 1e3 * v[0] for k, v in med.items()}, "wall_ms": {k: 1e3 * v[1] for k, v in med.items()},
        "cpu_ratio_to_direct": ratio,
        "drod_relax_message": r.message, "path": f.path, "load_steps": f.steps, "refined_steps": f.rejected,
        "path_newton_steps": f.newton, "direct_steps": d.iterations, "drod_relax_steps": r.iterations,
        "max_dphi_drod_relax_vs_ramp": float(np.max(np.abs(r.phi - ramp.phi))),
        "max_dphi_direct_vs_ramp": float(np.max(np.abs(d.phi - ramp.phi))),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--calls", type=int, default=40)
    ap.add_argument("--out", default="results/relax")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = [bench_case(n, a, N, args.repeats, args.calls) for n, a, N in CASES]
    machine = {
        "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(), "cpu_count": os.cpu_count(), "warp": version("warp-lang"),
        "numpy": np.__version__, "load_average_at_end": os.getloadavg(),
    }
    data = {"repeats": args.repeats, "calls": args.calls, "machine": machine, "cases": rows,
            "wall_s_total": time.perf_counter() - t0}
    lines = [
        "# `drod relax` against one direct relaxation",
        "",
        f"Machine: {machine['platform']}, {machine['cpu_count']} CPUs, Python {machine['python']}, warp {machine['warp']}; "
        f"load average at end {', '.join(f'{x:.1f}' for x in machine['load_average_at_end'])} (shared machine: the "
        f"ratios are per round, interleaved). Median of {args.repeats} rounds of {args.calls} calls each; "
        "method preconditioned, tol 1e-10.",
        "",
        "`direct` = `relax(n, alpha, N)` from the rest shape (one relaxation, the branch not checked); "
        "`drod relax` = `relax_from_rest` (the branch from the rest shape followed and checked in one launch; "
        "the ramp if that fails); `CLI` = `drod relax`'s `run()` in-process, output discarded (process start-up "
        "and Warp's import, ~1 s, not included); `ramp` = `run_ramp` on (0, alpha) in steps of 50, the fallback. "
        "`|dphi|` = max edge-angle difference from the ramp's equilibrium (steps of 10).",
        "",
        "| n | alpha | N | direct CPU [ms] | drod relax CPU [ms] | ratio | CLI ratio | ramp ratio | wall direct / drod relax [ms] | load steps (refined) | Newton steps | relaxation steps direct / drod relax | drod relax \\|dphi\\| |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        c, w, q = r["cpu_ms"], r["wall_ms"], r["cpu_ratio_to_direct"]
        lines.append(
            f"| {r['n']:g} | {r['alpha']:g} | {r['N']} | {c['direct']:.3f} | {c['drod_relax']:.3f} | "
            f"{q['drod_relax']:.2f} | {q['cli']:.2f} | {q['ramp']:.1f} | {w['direct']:.3f} / {w['drod_relax']:.3f} | "
            f"{r['load_steps']} ({r['refined_steps']}) | {r['path_newton_steps']} | "
            f"{r['direct_steps']} / {r['drod_relax_steps']} | {r['max_dphi_drod_relax_vs_ramp']:.1e} |")
    md = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "from_rest.json").write_text(json.dumps(data, indent=2) + "\n")
    (out / "from_rest.md").write_text(md)
    print(md)
    print(f"wrote {out / 'from_rest.json'} and {out / 'from_rest.md'}")


if __name__ == "__main__":
    main()
