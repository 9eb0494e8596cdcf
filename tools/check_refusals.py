"""Wall time, exit status and message of each hostile ``--out`` and each up-front cost refusal of
the commands (issue 19: each refused in under 2 s, before any work, with exit 2 and one line).

    python tools/check_refusals.py [--tree PATH] [--timeout S] [--repeats K]

``--tree``: the drod source tree to run (default: this one), e.g. an older checkout, to compare.
Prints one line per case: median wall and CPU time of K runs (a fresh interpreter each: imports
included), exit status, and the first stderr line. Times depend on the machine's load: note ``uptime``.
"""

from __future__ import annotations

import argparse
import os
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENARIO = ("name = 'refusals'\n[rod]\nn = 2\nsegments = 20\n[load]\npath = [0.0, 200.0, 0.0]\nstep = 10.0\n"
            "[reference]\ncompare = false\n[output]\nrerun = false\nfigures = false\n")


def _cases(tmp: Path):
    scen = tmp / "s.toml"
    scen.write_text(SCENARIO)
    csvf = tmp / "c.csv"
    csvf.write_text("x,y\n" + "".join(f"{300 + 2 * i},{100 + 8 * i}\n" for i in range(50)))
    afile = tmp / "afile"
    afile.write_text("user data\n")
    cmds = {
        "ramp": ["ramp", str(scen), "--quiet"],
        "continue": ["continue", "--n", "2", "--alpha-max", "200"],
        "folds": ["folds", "--n-min", "1.4", "--n-max", "1.6", "--workers", "1", "--quiet"],
        "fit": ["fit", str(csvf), "--n", "2", "--quiet"],
        "relax": ["relax", "--n", "2", "--alpha", "10", "--segments", "20"],
    }
    for name, argv in cmds.items():
        yield f"{name} --out a file", argv + ["--out", str(afile)], None
        yield f"{name} --out read-only (/sys)", argv + ["--out", "/sys"], None
        yield f"{name} --out busy", argv + ["--out", str(tmp / f"busy-{name}")], tmp / f"busy-{name}"
    yield "folds --seed-spacing 1e-6", ["folds", "--n-min", "1", "--n-max", "3", "--seed-spacing", "1e-6",
                                        "--out", str(tmp / "o1")], None
    yield "folds --n-max 1000", ["folds", "--n-min", "1", "--n-max", "1000", "--out", str(tmp / "o2")], None
    yield "relax --segments 10000000", ["relax", "--n", "2", "--alpha", "10", "--segments", "10000000"], None
    yield "continue --n 20", ["continue", "--n", "20", "--out", str(tmp / "o3")], None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", default=str(Path(__file__).resolve().parent.parent))
    ap.add_argument("--timeout", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    env = dict(os.environ, PYTHONPATH=a.tree)
    print(f"tree {a.tree}; load average {os.getloadavg()[0]:.2f}; median of {a.repeats} runs")
    for label, code in (("python + import numpy", "import numpy"), ("python + import drod.ramp", "import drod.ramp")):
        walls = []
        for _ in range(a.repeats):  # the floor every command pays before it can refuse anything
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], env=env, cwd=a.tree, check=True)
            walls.append(time.perf_counter() - t0)
        print(f"{label:34s} {statistics.median(walls):6.2f} s  (baseline)")
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        for label, argv, busy in _cases(tmp):
            holder = None
            if busy is not None:  # another drod holding the directory: the guard's own lock
                code = ("import sys, time; from drod.cli.outdir import claim; claim(sys.argv[1], command='other', "
                        "arguments={}); print('held', flush=True); time.sleep(600)")
                holder = subprocess.Popen([sys.executable, "-c", code, str(busy)], stdout=subprocess.PIPE,
                                          stderr=subprocess.DEVNULL, text=True, env=env, cwd=tmp)
                if holder.stdout.readline().strip() != "held":
                    holder.wait()
                    holder = None
                    print(f"{label:34s} (no drod.cli.outdir in this tree: no holder)")
                    continue
            walls, cpus, rc, line = [], [], None, ""
            for _ in range(a.repeats):
                r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                t0 = time.perf_counter()
                # cwd: not this tree's drod via sys.path[0]; own session: a timeout ends its workers too
                p = subprocess.Popen([sys.executable, "-c", "import sys; from drod.cli.main import main; "
                                      "sys.exit(main())", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env, cwd=tmp, start_new_session=True)
                try:
                    _, err = p.communicate(timeout=a.timeout)
                    rc, line = p.returncode, (err.strip().splitlines() or [""])[0]
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.communicate()
                    rc, line = "timeout", f"still running after {a.timeout:g} s (not refused)"
                walls.append(time.perf_counter() - t0)
                r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpus.append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
                if rc == "timeout":
                    break
            if holder is not None:
                holder.kill()
                holder.wait()
            print(f"{label:34s} {statistics.median(walls):6.2f} s wall {statistics.median(cpus):5.2f} s CPU  exit {rc}  "
                  f"{line[:150]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
