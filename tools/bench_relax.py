"""Benchmark of the Warp dynamic relaxation (drod.relax).

1. Per equilibrium, n = 2, alpha = 100, N = 25..400, each damping scheme: ONE relaxation started
   from the rest shape (phi0 = rest angles, load applied at once; it lands on the rest-shape branch,
   checked against relax_from_rest); pseudo-time steps, wall time of the kernel launch (median of
   --repeats runs), final residual, and the float64 floor of the residual (Newton step after numpy
   Newton polishing to stagnation). Fitted exponent of steps vs N.
2. Throughput: batches of 1, 4, 16, 64, 256 rods (N = 100, alpha spread over 50..150) run a FIXED
   number of steps (tol = 1e-300 never triggers), steps per second = rods * steps / wall (median).

Writes results/relax/bench.json and results/relax/bench.md and prints the markdown.
Usage: python tools/bench_relax.py [--repeats 5] [--out results/relax]
"""

from __future__ import annotations

import argparse
from importlib.metadata import version  # Warp's version: only drod's kernel modules import warp
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from drod.der.model import RodModel, gradient, hessian
from drod.der.tridiag import thomas_solve
from drod.der.relax import METHODS, RelaxParams, RodProblem, relax, relax_batch
from drod.ramp import relax_from_rest

NS = [25, 50, 100, 200, 400]
BATCHES = [1, 4, 16, 64, 256]


def rounding_floor(n, alpha, phi):
    """Smallest ||H^-1 g||_inf reachable in float64: Newton-polish until the step stops shrinking."""
    m = RodModel(n, phi.size)
    best = np.inf
    for _ in range(20):
        step = thomas_solve(*hessian(m, phi, alpha), gradient(m, phi, alpha))
        r = float(np.abs(step).max())
        if r >= best:
            break
        best = r
        phi = phi - step
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="results/relax")
    ap.add_argument("--batch-steps", type=int, default=2000)
    args = ap.parse_args(argv)

    n, alpha = 2.0, 100.0
    relax(n, alpha, 25)  # compile / load the kernels outside the timings

    per_n = []
    for method in METHODS:
        params = RelaxParams(method=method)
        for N in NS:
            runs, cpu = [], []
            for _ in range(args.repeats):
                t0 = time.process_time()
                runs.append(relax(n, alpha, N, params=params))
                cpu.append(time.process_time() - t0)
            r = runs[0]
            ramp = relax_from_rest(n, alpha, N, params=params)
            per_n.append(
                {
                    "method": method,
                    "N": N,
                    "status": r.status,
                    "iterations": r.iterations,
                    "wall_s_median": statistics.median(x.wall_s for x in runs),
                    "wall_s_all": [x.wall_s for x in runs],
                    # process CPU time of the whole relax() call (host set-up included): robust to
                    # other processes sharing the machine, unlike the wall time
                    "cpu_s_median": statistics.median(cpu),
                    "cpu_ns_per_edge_step": 1e9 * statistics.median(cpu) / (r.iterations * N),
                    "residual": r.residual,
                    "tol": params.tol,
                    "residual_floor": rounding_floor(n, alpha, r.phi),
                    "same_branch_as_ramp": bool(np.abs(r.phi - ramp.phi).max() < 1e-8),
                    "ramp_iterations": ramp.iterations,
                    "tip_y": r.tip_y,
                    "clamp_curvature": r.clamp_curvature,
                }
            )
    exponents = {}
    for method in METHODS:
        rows = [p for p in per_n if p["method"] == method]
        exponents[method] = float(np.polyfit(np.log(NS), np.log([p["iterations"] for p in rows]), 1)[0])

    throughput = []
    fixed = RelaxParams(tol=1e-300, max_iterations=args.batch_steps)
    for B in BATCHES:
        problems = [RodProblem(n, float(a), 100) for a in np.linspace(50.0, 150.0, B)]
        walls, cpu = [], []
        for _ in range(args.repeats):
            t0 = time.process_time()
            res = relax_batch(problems, params=fixed)
            cpu.append(time.process_time() - t0)
            walls.append(res[0].wall_s)
        steps = sum(r.iterations for r in res)
        w = statistics.median(walls)
        throughput.append(
            {
                "rods": B,
                "N": 100,
                "steps_per_rod": args.batch_steps,
                "wall_s_median": w,
                "rod_steps_per_s": steps / w,
                "cpu_s_median": statistics.median(cpu),
                "rod_steps_per_cpu_s": steps / statistics.median(cpu),
                "edge_updates_per_s": steps * 100 / w,
            }
        )

    machine = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "warp": version("warp-lang"),
        "numpy": np.__version__,
        "load_average_at_end": os.getloadavg(),
        "note": "Warp CPU kernels run one rod per thread; a CPU launch executes the threads serially",
    }
    data = {
        "case": {"n": n, "alpha": alpha, "start": "rest shape, full load at once (single relaxation)"},
        "repeats": args.repeats,
        "machine": machine,
        "per_resolution": per_n,
        "iterations_exponent_vs_N": exponents,
        "batch_throughput": throughput,
    }

    lines = [
        "# drod relax benchmark",
        "",
        f"Machine: {machine['platform']}, {machine['processor']}, {machine['cpu_count']} CPUs, "
        f"Python {machine['python']}, warp {machine['warp']}; load average at end "
        f"{', '.join(f'{x:.1f}' for x in machine['load_average_at_end'])} (machine shared: compare CPU times).",
        f"Case: n = {n:g}, alpha = {alpha:g}, one relaxation from the rest shape; wall = median of "
        f"{args.repeats} kernel launches. `floor` = float64 floor of the Newton-step residual.",
        "",
        "| method | N | status | steps | wall [ms] | CPU [ms] | CPU ns/(edge step) | residual [rad] | floor [rad] | same branch as ramp | ramp steps |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for p in per_n:
        lines.append(
            f"| {p['method']} | {p['N']} | {p['status']} | {p['iterations']} | {1e3 * p['wall_s_median']:.2f} | "
            f"{1e3 * p['cpu_s_median']:.2f} | {p['cpu_ns_per_edge_step']:.1f} | "
            f"{p['residual']:.2e} | {p['residual_floor']:.1e} | {p['same_branch_as_ramp']} | {p['ramp_iterations']} |"
        )
    lines += ["", "Fitted exponent of steps vs N: " + ", ".join(f"{k} {v:.2f}" for k, v in exponents.items()), ""]
    lines += [
        f"Batch throughput (viscous, N = 100, {args.batch_steps} steps per rod, alpha in 50..150):",
        "",
        "| rods | wall [ms] | rod-steps/s (wall) | edge updates/s (wall) | rod-steps/CPU-s |",
        "|---:|---:|---:|---:|---:|",
    ]
    for t in throughput:
        lines.append(
            f"| {t['rods']} | {1e3 * t['wall_s_median']:.2f} | {t['rod_steps_per_s']:.3g} | {t['edge_updates_per_s']:.3g} | "
            f"{t['rod_steps_per_cpu_s']:.3g} |"
        )
    md = "\n".join(lines) + "\n"

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(data, indent=2) + "\n")
    (out / "bench.md").write_text(md)
    print(md)
    print(f"wrote {out / 'bench.json'} and {out / 'bench.md'}")


if __name__ == "__main__":
    main()
