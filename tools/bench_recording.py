"""Benchmark: what the rerun recording costs a ramp, in memory and in CPU time.

  memory  a 50-leg zig-zag through the n = 2 fold pair (N = 50, path 0, 200, 140, 200, ..., 140,
          step 5: 50 snaps, each with its own timeline), `drod ramp` with the recording and with
          `--no-rerun`: peak resident set size of the process and everything it waits for
          (os.wait4's ru_maxrss), --mem-repeats rounds, interleaved;
  cpu     scenarios/quick.toml as a user runs it (`drod ramp scenarios/quick.toml`, figure
          included) with the recording and with `--no-rerun`: CPU time (user + system of the
          process and its children) and wall time, --repeats rounds interleaved; the table gives
          the medians and the median of the per-round ratios.

Each run is a fresh `drod ramp` process (drod.cli.main) into its own output directory. Writes
results/recording/bench.json and results/recording/bench.md and prints the markdown.
Usage: python tools/bench_recording.py [--repeats 5] [--mem-repeats 1] [--out results/recording]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ZIGZAG = """\
name = "zigzag50"
[rod]
n = 2
segments = 50
[load]
path = {path}
step = 5.0
[output]
rerun = true
figures = false
"""


def run(args: list[str]) -> dict:
    """One `drod ...` (drod.cli.main) in a fresh process: exit code, CPU [s], wall [s], peak RSS [MiB]."""
    t0 = time.perf_counter()
    cmd = [sys.executable, "-c", "import sys; from drod.cli import main; sys.exit(main(sys.argv[1:]))", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        raise SystemExit(f"drod {' '.join(args)} exited {code}: {err.strip()[-400:]}")
    return {"cpu_s": ru.ru_utime + ru.ru_stime, "wall_s": wall, "peak_rss_mb": ru.ru_maxrss / 1024.0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--mem-repeats", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "results" / "recording"))
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    res: dict = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                             "loadavg_before": load_before}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        zig = tmp / "zigzag50.toml"
        zig.write_text(ZIGZAG.format(path=[0.0] + [200.0, 140.0] * 25))
        mem = {"rerun": [], "no_rerun": []}
        for r in range(a.mem_repeats):
            for key, extra in (("rerun", []), ("no_rerun", ["--no-rerun"])):
                m = run(["ramp", str(zig), "--out", str(tmp / f"zig-{key}-{r}"), "--quiet", *extra])
                if key == "rerun":
                    m["rrd_mb"] = (tmp / f"zig-{key}-{r}" / "ramp.rrd").stat().st_size / 2**20
                mem[key].append(m)
        quick = ROOT / "scenarios" / "quick.toml"
        cpu = {"rerun": [], "no_rerun": []}
        for r in range(a.repeats):
            for key, extra in (("rerun", []), ("no_rerun", ["--no-rerun"])):
                cpu[key].append(run(["ramp", str(quick), "--out", str(tmp / f"quick-{key}-{r}"), "--quiet", *extra]))
    res["memory_zigzag50"] = mem
    res["cpu_quick"] = cpu
    res["machine"]["loadavg_after"] = os.getloadavg()
    peak = {k: statistics.median(m["peak_rss_mb"] for m in v) for k, v in mem.items()}
    cpu_med = {k: statistics.median(m["cpu_s"] for m in v) for k, v in cpu.items()}
    wall_med = {k: statistics.median(m["wall_s"] for m in v) for k, v in cpu.items()}
    ratios = [x["cpu_s"] / y["cpu_s"] for x, y in zip(cpu["rerun"], cpu["no_rerun"])]
    res["summary"] = {"peak_rss_mb": peak, "peak_rss_ratio": peak["rerun"] / peak["no_rerun"], "cpu_s": cpu_med,
                      "wall_s": wall_med, "cpu_ratio_median": statistics.median(ratios), "cpu_ratios": ratios}
    (out / "bench.json").write_text(json.dumps(res, indent=1) + "\n")
    s = res["summary"]
    md = f"""# What the recording costs a ramp

`python tools/bench_recording.py --repeats {a.repeats} --mem-repeats {a.mem_repeats}` (fresh `drod ramp`
processes, interleaved; load average {load_before[0]:.1f} before, {res['machine']['loadavg_after'][0]:.1f} after, on
{res['machine']['cpus']} CPUs shared with other work).

| case | with the recording | `--no-rerun` | ratio |
|---|---|---|---|
| 50-leg zig-zag (n = 2, N = 50, 50 snaps): peak RSS | {peak['rerun']:.0f} MiB | {peak['no_rerun']:.0f} MiB | {s['peak_rss_ratio']:.2f} |
| quick: CPU time, median of {a.repeats} | {cpu_med['rerun']:.2f} s | {cpu_med['no_rerun']:.2f} s | {s['cpu_ratio_median']:.2f} (median of per-round ratios) |
| quick: wall time, median of {a.repeats} | {wall_med['rerun']:.2f} s | {wall_med['no_rerun']:.2f} s | {wall_med['rerun'] / wall_med['no_rerun']:.2f} |

The zig-zag's recording is {statistics.median(m['rrd_mb'] for m in mem['rerun']):.0f} MiB on disk. Before the
recorder streamed (rerun's footer manifest held in memory, growing with chunks x timelines, and the file
compacted at the end), the same zig-zag peaked at 2213 MiB against 308 MiB (7.2x; `/usr/bin/time -v`, main
at dd6cbc5).
"""
    (out / "bench.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
