"""Time and memory of drod fit's photo front end (read + extract + extraction.png) against the
photo's size, on the seed's synthetic photo (n = 2, alpha = 15.3, 7 px filament) scaled up to a
phone's sizes (bilinear, JPEG quality 90: the filament is as many times wider).

    python tools/bench_extract.py [--sizes 0.4,4,24] [--repeats 3] [--out results/fit/extract.md]

Each run is a fresh process (imports included, as a user's command pays them), measured for wall
and CPU time (user + sys) and peak resident memory (the child's own VmHWM). Prints and writes the
median of the repeats with the machine's load average beside it.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CHILD = r"""
import sys, time
t0 = time.perf_counter()
from drod.fit.photo import read_photo
from drod.fit.image import extract_centreline
from drod import plots
a = read_photo(sys.argv[1])
ex = extract_centreline(a)
plots.extraction_figure(ex, sys.argv[2], image=a)
# the peak of this process's own memory since exec (VmHWM): wait4's / getrusage's ru_maxrss
# include the parent's high-water mark, inherited at fork (this tool made the photos in it)
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
print(ex.success, ex.factor, len(ex.centreline.points) if ex.success else 0, time.perf_counter() - t0, hwm)
"""


def _photo(mpx: float, path: Path) -> tuple[int, int]:
    import numpy as np
    from PIL import Image

    from drod.fit.synthetic import SyntheticFilament, model_solution, render_photo

    spec = SyntheticFilament(n=2.0, alpha=15.3)
    img, _ = render_photo(spec, model_solution(spec), seed=0)
    h, w = img.shape[:2]
    z = (mpx * 1e6 / (h * w)) ** 0.5
    im = Image.fromarray(np.asarray(img))
    if abs(z - 1) > 1e-3:
        im = im.resize((int(round(w * z)), int(round(h * z))), Image.BILINEAR)
    im.save(path, quality=90)
    return im.size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="0.4,4,24", help="photo sizes in Mpx")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="results/fit/extract.md")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for mpx in (float(s) for s in a.sizes.split(",")):
            src = Path(tmp) / f"p{mpx:g}.jpg"
            w, h = _photo(mpx, src)
            walls, cpus, rss = [], [], []
            for _ in range(a.repeats):
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                t = time.perf_counter()
                out = subprocess.run([sys.executable, "-c", _CHILD, str(src), str(Path(tmp) / "x.png")],
                                     capture_output=True, text=True, check=True).stdout.split()
                walls.append(time.perf_counter() - t)
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpus.append((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
                rss.append(int(out[4]) / 1024.0)  # the child's own VmHWM, kB -> MB
            ok, factor = out[0] == "True", int(out[1])
            row = (f"| {w} x {h} ({w * h / 1e6:.1f} Mpx) | {'yes' if ok else 'NO'} | 1/{factor} | "
                   f"{statistics.median(walls):.1f} | {statistics.median(cpus):.1f} | {max(rss):.0f} |")
            print(row, flush=True)
            rows.append(row)
    load = os.getloadavg()
    text = "\n".join([
        "# drod fit: the photo front end's cost against the photo's size",
        "",
        f"`python tools/bench_extract.py --sizes {a.sizes} --repeats {a.repeats}`: read + extract + "
        "extraction.png in a fresh process (imports included), median of the repeats; peak memory is "
        "the child's own high-water mark (VmHWM at its end; ru_maxrss would include this tool's, "
        "inherited at fork), the largest of the repeats.",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, load average {load[0]:.1f} / {load[1]:.1f} / "
        f"{load[2]:.1f} at the end (a shared machine: compare CPU, not wall).",
        "",
        "| photo | extracted | scale used | wall (s) | CPU (s) | peak memory (MB) |",
        "|---|---|---|---|---|---|",
        *rows, ""])
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
