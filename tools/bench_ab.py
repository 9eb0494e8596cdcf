"""A/B benchmark of two source trees of drod: the per-call CPU cost of the single-equilibrium API,
measured in interleaved rounds (one fresh process per tree and round), so a refactor can show that
it changed no speed on a shared, noisy machine (compare the ratios, measured in one run).

    python tools/bench_ab.py OLD_TREE NEW_TREE [--rounds 5] [--out results/relax/ab.md]

A tree is a checkout of drod (e.g. ``git worktree add --detach /tmp/old main~3``); each process
runs with ``PYTHONPATH=TREE``. Cases (n = 2, N = 100, from the rest shape): ``relax`` (newton,
alpha = 100, 200 calls), ``relax_from_rest`` (alpha = 150, 100 calls), ``relax`` viscous and
kinetic (alpha = 100, 20 calls each). Printed and written: the median CPU ms per call of each tree
and the ratio NEW / OLD.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

CASES = {
    "relax newton": ("relax(2, 100.0, 100)", 200),
    "relax_from_rest": ("relax_from_rest(2, 150.0, 100)", 100),
    "relax viscous": ("relax(2, 100.0, 100, params=RelaxParams(method='viscous'))", 20),
    "relax kinetic": ("relax(2, 100.0, 100, params=RelaxParams(method='kinetic'))", 20),
}

CHILD = """
import json, time
from drod import relax, relax_from_rest, RelaxParams
out = {}
for name, (call, k) in CASES.items():
    f = eval("lambda: " + call)
    f()  # compile / warm the workspace
    t = time.process_time()
    for _ in range(k):
        f()
    out[name] = (time.process_time() - t) / k * 1e3
print(json.dumps(out))
"""


def run_tree(tree: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    code = f"CASES = {CASES!r}\n" + CHILD
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    runs = {"old": [], "new": []}
    for r in range(a.rounds):
        for which, tree in (("old", a.old), ("new", a.new)):
            runs[which].append(run_tree(tree))
            print(f"round {r + 1} {which}: " + ", ".join(f"{k} {v:.3f}" for k, v in runs[which][-1].items()), flush=True)
    load = os.getloadavg()
    lines = [f"# A/B: {a.new} against {a.old}", "",
             f"Machine: {platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}; "
             f"load average at end {load[0]:.1f}, {load[1]:.1f}, {load[2]:.1f} (shared: compare the ratios). "
             f"{a.rounds} interleaved rounds, one process per tree and round; median CPU ms per call. "
             f"{time.strftime('%Y-%m-%d')}.", "",
             f"Reproduce: `python tools/bench_ab.py {a.old} {a.new} --rounds {a.rounds}`", "",
             "| case | old CPU [ms] | new CPU [ms] | new / old | spread of old (min-max) |", "|---|---:|---:|---:|---|"]
    for name in CASES:
        o = [x[name] for x in runs["old"]]
        n = [x[name] for x in runs["new"]]
        mo, mn = statistics.median(o), statistics.median(n)
        lines.append(f"| {name} | {mo:.3f} | {mn:.3f} | {mn / mo:.2f} | {min(o):.3f}-{max(o):.3f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
