"""The coil photos of every rendered set of the hard benchmark, fitted by `drod fit` (issue 18).

The states whose turns lie against one another (n = 4 at alpha = 30, n = 3 at alpha = 10) are
what the held-out sets lose most (results/fit/coil-survey.md). This renders those photos of the
tuned set, the first fresh set and the held-out sets held3 onwards (the seeds and shifts of
results/fit/hard-*.md), with their format variants, and fits each as tools/bench_fit_hard.py
does (the photo's own flags, one process per fit, `--jobs` at a time). One JSON line per fit
is appended to ``--out`` as it is obtained; a rerun skips the fits already there. With
``--against`` (an earlier run's JSONL) it prints both runs' verdicts side by side, changed
ones marked, and the counts.

    python tools/survey_coils.py --photos /work/wt --out coils.jsonl [--jobs 2] [--against OLD.jsonl]

Timings are recorded, but with two fits at a time on a 2-core machine they are not the
benchmark's: compare verdicts here, times in tools/bench_fit_hard.py.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_fit_hard import entries, fit_entry, render_all  # noqa: E402
from photoreal.cases import hard_set  # noqa: E402

# (label, seed base, shift): the tuned set, the first fresh set, held3 onwards (hard-held*.md)
SETS = [("hard", 1000, 0), ("fresh", 5000, 5)] + [
    (f"held{i}", 9000 + 4000 * (i - 3), 11 + 6 * (i - 3)) for i in range(3, 17)]
# the states whose turns lie against one another
COILS = {(4.0, 30.0), (3.0, 10.0)}


def _fit_args():
    return argparse.Namespace(timeout=150.0, timeout_24mpx=300.0, rss_cap_gb=6.0, cpu_cap=None,
                              cpu_cap_24mpx=None)


def compare(old, new):
    """Lines: each fit's verdict in both runs (changed ones marked ++ / --), and the counts."""
    def key(r):
        return (r["set"], r["name"])

    def cell(r):
        if r is None:
            return "-"
        if not r["success"]:
            return f"exit {r['exit']}"
        s = f"{100 * r['alpha_rel_err']:+.2f} % +-{50 * (r['interval'][1] - r['interval'][0]) / r['alpha_true']:.2g}"
        return s if r["good"] else f"{s} (not good)"

    a = {key(r): r for r in old}
    b = {key(r): r for r in new}
    lines = []
    for k in sorted(set(a) | set(b)):
        ra, rb = a.get(k), b.get(k)
        ga, gb = bool(ra and ra["good"]), bool(rb and rb["good"])
        mark = "  " if ga == gb else ("++" if gb else "--")
        lines.append(f"{mark} {k[0]:7s} {k[1]:44s} {cell(ra):24s} {cell(rb)}")
    for name, rows in (("old", old), ("new", new)):
        good = sum(r["good"] for r in rows)
        loose = sum(1 for r in rows if r["success"] and not r["good"])
        miss = sum(1 for r in rows if r["success"] and not r["covers"])
        lines.append(f"{name}: {good}/{len(rows)} good, {loose} exit 0 but not good, {miss} exit 0 not covering")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=Path, required=True, help="renders into PHOTOS/photos-LABEL")
    ap.add_argument("--out", type=Path, required=True, help="JSONL, appended as fits finish")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--sets", nargs="*", help="labels of SETS to run (default: all)")
    ap.add_argument("--against", type=Path, help="an earlier run's JSONL to compare with")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error("--jobs must be at least 1")
    unknown = sorted(set(args.sets or ()) - {label for label, _, _ in SETS})
    if unknown:
        ap.error(f"unknown set(s) {', '.join(unknown)}: the sets are {', '.join(label for label, _, _ in SETS)}")
    if args.against is not None and not args.against.is_file():
        ap.error(f"--against: no such file: {args.against}")
    done = []
    if args.out.exists():
        done = [json.loads(line) for line in args.out.read_text().splitlines() if line.strip()]
    have = {(r["set"], r["name"]) for r in done}
    todo = []
    for label, base, shift in SETS:
        if args.sets and label not in args.sets:
            continue
        specs = [s for s in hard_set(base, shift) if (float(s.n), float(s.alpha)) in COILS]
        photos = args.photos / f"photos-{label}"
        render_all(photos, specs, log=lambda m: print(m, flush=True))
        by_name = {s.name: s for s in specs}
        for name, photo, meta, variant in entries(photos, specs):
            if (label, name) not in have:
                todo.append((label, name, photo, meta, variant, by_name[meta["name"]], photos / "fits"))

    def run(item):
        label, name, photo, meta, variant, spec, fits = item
        r = fit_entry(name, photo, meta, variant, spec, fits, _fit_args())
        r["set"] = label
        return r

    args.out.parent.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=args.jobs) as pool, args.out.open("a") as fh:
        for r in pool.map(run, todo):
            fh.write(json.dumps(r) + "\n")
            fh.flush()
            done.append(r)
            print(f"{r['set']} {r['name']}: exit {r['exit']}, {'good' if r['good'] else 'not good'}", flush=True)
    if args.against is not None:
        old = [json.loads(line) for line in args.against.read_text().splitlines() if line.strip()]
        print("\n".join(compare(old, done)))


if __name__ == "__main__":
    main()
