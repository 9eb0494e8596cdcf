"""Benchmark of ``drod folds --out-of-plane`` against the plain fold map (issue 22: within 3x).

    python tools/bench_out_of_plane_folds.py [--n-min 1] [--n-max 8.5] [--runs 1] [--poisson 0.35]

Runs, interleaved, the plain fold map (compute_fold_map, one worker, cusps confirmed: what
``drod folds --workers 1`` computes) and the out-of-plane onset curve (compute_onset_map, what
``--out-of-plane`` adds), each from scratch, and reports per run the CPU time of each
(time.process_time(): one process, one BLAS thread) and wall time, with the load average; the
ratio is (fold map + onset map) / fold map on CPU, the medians over --runs. Writes
results/out_of_plane/bench_folds.md. The machine is shared: CPU time is the measure, wall time
is reported beside it.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-min", type=float, default=1.0)
    ap.add_argument("--n-max", type=float, default=8.5)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--poisson", type=float, default=0.35)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "results" / "out_of_plane")
    args = ap.parse_args(argv)

    from drod.reference.foldmap import compute_fold_map
    from drod.reference.out_of_plane import compute_onset_map

    rows = []
    for r in range(args.runs):
        load0 = os.getloadavg()[0]
        with tempfile.TemporaryDirectory() as work:
            w0, c0 = time.perf_counter(), time.process_time()
            fmap = compute_fold_map(args.n_min, args.n_max, store=work, workers=1)
            wf, cf = time.perf_counter() - w0, time.process_time() - c0
        w0, c0 = time.perf_counter(), time.process_time()
        om = compute_onset_map(args.n_min, args.n_max, poisson=args.poisson)
        wo, co = time.perf_counter(), time.process_time()
        wo, co = wo - w0, co - c0
        rows.append({"fold_cpu": cf, "fold_wall": wf, "oop_cpu": co, "oop_wall": wo, "load": (load0, os.getloadavg()[0]),
                     "curves": len(fmap.curves), "cusps": len(fmap.cusps), "oop": om.message})
        print(f"run {r}: fold map {cf:.1f} s CPU ({wf:.1f} s wall), onset curve {co:.1f} s CPU ({wo:.1f} s wall); "
              f"ratio (CPU) {(cf + co) / cf:.2f}; load {load0:.1f} -> {os.getloadavg()[0]:.1f}; {om.message}",
              flush=True)
    med = lambda k: statistics.median(x[k] for x in rows)  # noqa: E731
    ratio = (med("fold_cpu") + med("oop_cpu")) / med("fold_cpu")
    lines = [f"# drod folds --out-of-plane vs the plain fold map, n = {args.n_min:g} to {args.n_max:g}",
             "", f"`python tools/bench_out_of_plane_folds.py --n-min {args.n_min:g} --n-max {args.n_max:g} "
             f"--runs {args.runs}` ({platform.node()}, {os.cpu_count()} CPUs, shared; one process, one BLAS thread)", "",
             "| run | fold map CPU (s) | wall (s) | onset curve CPU (s) | wall (s) | load avg start/end |", "|---|---|---|---|---|---|"]
    for i, x in enumerate(rows):
        lines.append(f"| {i} | {x['fold_cpu']:.1f} | {x['fold_wall']:.1f} | {x['oop_cpu']:.1f} | {x['oop_wall']:.1f} | "
                     f"{x['load'][0]:.1f} / {x['load'][1]:.1f} |")
    lines += ["", f"Median CPU ratio (fold map + onset curve) / fold map: **{ratio:.2f}** (the issue's bound: 3).",
              "", f"Onset curve: {rows[-1]['oop']}", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_folds.md").write_text("\n".join(lines))
    print(f"median CPU ratio {ratio:.2f}; wrote {args.out / 'bench_folds.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
