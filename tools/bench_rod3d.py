"""Benchmark: the 3D ramp of n = 2 (N = 100) from alpha = 0 to 250 and back against the planar ramp on
the same path (issue 23's target: <= 20x), interleaved in one process, CPU time beside wall time.

Two levels, timed in turn (planar, 3D, planar, 3D, ...), medians reported: the solvers --repeats
times, the commands --cli-repeats times (each ~10 s of CPU):
  * solver: drod.ramp.run_ramp (planar DER, its defaults) against drod.rod3d.ramp.run_ramp3d;
  * command: ``drod ramp`` on the two scenarios (the planar one without its reference check, so
    that both do the same work: ramp, events, recording, figure) into temporary directories.
Writes results/rod3d/bench.md and bench.json (with the machine's load average) and prints the
markdown.

    python tools/bench_rod3d.py [--repeats 5] [--cli-repeats 3] [--out results/rod3d]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from drod.cli.main import main
from drod.der import RelaxParams
from drod.ramp import RampParams, run_ramp
from drod.rod3d.ramp import Ramp3DParams, run_ramp3d

PATH = (0.0, 250.0, 0.0)
N, n, STEP = 100, 2, 2.0

SCENARIO = """# benchmark scenario (tools/bench_rod3d.py)
name = "{name}"
[rod]
n = 2
segments = 100
model = "{model}"
[load]
path = [0.0, 250.0, 0.0]
step = 2.0
[reference]
compare = false
"""


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def main_() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cli-repeats", type=int, default=3)
    ap.add_argument("--out", default="results/rod3d")
    args = ap.parse_args()
    load0 = os.getloadavg()
    # warm up: kernels compiled and loaded
    run_ramp(n, N, RampParams(path=(0.0, 4.0), step=2.0), relax_params=RelaxParams())
    run_ramp3d(n, N, Ramp3DParams(path=(0.0, 4.0), step=2.0))
    rows = {k: [] for k in ("planar_solver", "rod3d_solver", "planar_cli", "rod3d_cli")}
    info = {}
    with tempfile.TemporaryDirectory() as tmp:
        scen = {}
        for model in ("planar", "3d"):
            p = Path(tmp) / f"{model}.toml"
            p.write_text(SCENARIO.format(name=f"bench-{model}", model=model))
            scen[model] = p
        for r in range(args.repeats):
            res, w, c = timed(lambda: run_ramp(n, N, RampParams(path=PATH, step=STEP), relax_params=RelaxParams()))
            rows["planar_solver"].append((w, c))
            info["planar"] = {"equilibria": len(res.records), "jumps": len(res.jumps),
                              "jump_alphas": [j.alpha for j in res.jumps]}
            res3, w, c = timed(lambda: run_ramp3d(n, N, Ramp3DParams(path=PATH, step=STEP)))
            rows["rod3d_solver"].append((w, c))
            info["3d"] = {"equilibria": len(res3.records), "events": [(e.kind, e.direction, e.bracket)
                                                                     for e in res3.events],
                          "relaxations": res3.relaxations, "iterations": res3.iterations,
                          "status": res3.status}
            if r >= args.cli_repeats:
                continue
            for model, key in (("planar", "planar_cli"), ("3d", "rod3d_cli")):
                out = Path(tmp) / f"out-{model}-{r}"
                with contextlib.redirect_stdout(io.StringIO()):
                    rc, w, c = timed(lambda: main(["ramp", str(scen[model]), "--out", str(out), "--quiet"]))
                if rc != 0:
                    raise SystemExit(f"drod ramp {model} failed with status {rc}")
                rows[key].append((w, c))
    load1 = os.getloadavg()
    med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for k, v in rows.items()}
    ratio_solver = statistics.median(b[1] / a[1] for a, b in zip(rows["planar_solver"], rows["rod3d_solver"]))
    ratio_cli = statistics.median(b[1] / a[1] for a, b in zip(rows["planar_cli"], rows["rod3d_cli"]))
    ratio_solver_w = statistics.median(b[0] / a[0] for a, b in zip(rows["planar_solver"], rows["rod3d_solver"]))
    ratio_cli_w = statistics.median(b[0] / a[0] for a, b in zip(rows["planar_cli"], rows["rod3d_cli"]))
    lines = [
        "# 3D ramp against the planar ramp (n = 2, N = 100, alpha 0 -> 250 -> 0, step 2)", "",
        "`python tools/bench_rod3d.py` (interleaved, median of "
        f"{args.repeats} solver and {args.cli_repeats} command rounds; {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
        f"{load0[0]:.1f} before / {load1[0]:.1f} after: a shared, loaded machine)", "",
        "| run | wall [s] | CPU [s] |", "|---|---|---|",
    ]
    for k, label in (("planar_solver", "planar DER ramp (run_ramp)"), ("rod3d_solver", "3D ramp (run_ramp3d)"),
                     ("planar_cli", "`drod ramp` planar (no reference check)"),
                     ("rod3d_cli", "`drod ramp` 3D (events, recording, figure)")):
        lines.append(f"| {label} | {med[k][0]:.2f} | {med[k][1]:.2f} |")
    lines += ["", f"3D / planar, median of per-round ratios: solver {ratio_solver:.1f}x CPU ({ratio_solver_w:.1f}x wall), "
              f"command {ratio_cli:.1f}x CPU ({ratio_cli_w:.1f}x wall); issue 23's target <= 20x: "
              f"{'met' if max(ratio_solver, ratio_cli) <= 20 else 'NOT met'}.",
              "Per-round CPU ratios (the load's noise): solver "
              + ", ".join(f"{b[1] / a[1]:.1f}" for a, b in zip(rows["planar_solver"], rows["rod3d_solver"]))
              + "; command " + ", ".join(f"{b[1] / a[1]:.1f}" for a, b in zip(rows["planar_cli"], rows["rod3d_cli"]))
              + ".", "",
              f"Planar: {info['planar']['equilibria']} equilibria, jumps at alpha = "
              f"{', '.join(f'{a:.4f}' for a in info['planar']['jump_alphas'])}.",
              f"3D: {info['3d']['equilibria']} equilibria, {info['3d']['relaxations']} relaxations, "
              f"{info['3d']['iterations']} Newton iterations; events: "
              + "; ".join(f"{k} ({d}) in [{b[0]:.6f}, {b[1]:.6f}]" for k, d, b in info["3d"]["events"])]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.md").write_text("\n".join(lines) + "\n")
    (out / "bench.json").write_text(json.dumps({"median_wall_cpu": med, "ratio_cpu_solver": ratio_solver,
                                                "ratio_cpu_command": ratio_cli, "ratio_wall_solver": ratio_solver_w,
                                                "ratio_wall_command": ratio_cli_w, "runs": rows, "info": info,
                                                "loadavg": [load0, load1]}, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main_())
