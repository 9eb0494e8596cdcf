"""Benchmark of drod fit on synthetic data: alpha error, interval coverage and time against the
noise level, the pixel scale and the fraction of the centreline hidden (CSV input), and against
sensor noise and pixel scale for photos.

    python tools/bench_fit.py [--seeds 3] [--quick]

One factor varies at a time around a base case (n = 2, alpha = 60, L = 600 mm, d = 1.75 mm,
4 px/mm, 3 degree tilt; CSV noise 0.5 px, nothing hidden beyond the crossings). Each fit is
appended to results/fit/bench.jsonl as it finishes (a rerun skips what is there: delete the file
to start over); results/fit/bench.md is the table of medians over seeds. Wall and CPU time
(time.process_time) are per fit, branch included; the machine's load average is recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

OUT = Path("results/fit")

BASE = dict(n=2.0, alpha=60.0, piece=0, px_per_mm=4.0, noise=0.5, hidden=0.0, photo_noise=4.0)
CSV_SWEEPS = {
    "noise": ("noise", [0.2, 0.5, 1.0, 2.0, 4.0]),
    "scale": ("px_per_mm", [1.0, 2.0, 4.0, 8.0]),
    "hidden": ("hidden", [0.0, 0.2, 0.4, 0.6]),
}
PHOTO_SWEEPS = {
    "photo_noise": ("photo_noise", [2.0, 8.0, 16.0]),
    "photo_scale": ("px_per_mm", [2.0, 4.0, 6.0]),
}


# the coverage: n = 1.5, 2, 3, alpha from ~15 to 400, the seed's case, a snapped state
# in a bistable window (n = 2 at 170 on piece 1), as photos and as CSVs (base settings otherwise)
CASES = [(1.5, 15.0, 0), (1.5, 400.0, 1), (2.0, 15.3, 0), (2.0, 170.0, 1), (3.0, 60.0, 0), (3.0, 400.0, 1)]


def _key(kind, cfg, seed):
    return json.dumps({"kind": kind, **cfg, "seed": seed}, sort_keys=True)


def run_one(kind, cfg, seed):
    from drod.fit import Centreline, fit_centreline
    from drod.fit.synthetic import PhotoStyle, SyntheticFilament, digitised_points, model_solution, render_photo

    spec = SyntheticFilament(n=cfg["n"], alpha=cfg["alpha"], piece=cfg["piece"], px_per_mm=cfg["px_per_mm"])
    sol = model_solution(spec)
    t0, c0 = time.perf_counter(), time.process_time()
    if kind == "csv":
        pts, _ = digitised_points(spec, sol, noise_px=cfg["noise"], hide_fraction=cfg["hidden"], seed=seed)
        cl = Centreline.from_ordered(pts)
        t0, c0 = time.perf_counter(), time.process_time()
    else:
        from drod.fit.image import extract_centreline

        img, _ = render_photo(spec, sol, style=PhotoStyle(noise=cfg["photo_noise"]), seed=seed)
        t0, c0 = time.perf_counter(), time.process_time()
        cl = extract_centreline(img).centreline
    try:
        res = fit_centreline(cl, cfg["n"])
    except ValueError as exc:
        return {"error": str(exc), "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
    lo, hi = res.alpha_interval
    return {"alpha": res.alpha, "rel_error": (res.alpha - cfg["alpha"]) / cfg["alpha"],
            "interval": [lo, hi], "covers": bool(lo <= cfg["alpha"] <= hi),
            "piece_ok": res.piece == cfg["piece"], "rms_px": res.rms_px, "tau": res.tau,
            "points": int(len(cl.points)), "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}


def _cfg(p, v):
    if p == "case":
        n, alpha, piece = v
        return dict(BASE, n=n, alpha=alpha, piece=piece)
    return dict(BASE, **{p: v})


def _fmt(v):
    return "n={:g} a={:g} piece {}".format(*v) if isinstance(v, (tuple, list)) else f"{v:g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="one seed, CSV sweeps only")
    a = ap.parse_args(argv)
    seeds = range(1 if a.quick else a.seeds)
    OUT.mkdir(parents=True, exist_ok=True)
    log = OUT / "bench.jsonl"
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            rec = json.loads(line)
            done[rec["key"]] = rec
    plan = [("csv", name, p, v) for name, (p, vals) in CSV_SWEEPS.items() for v in vals]
    if not a.quick:
        plan += [("photo", name, p, v) for name, (p, vals) in PHOTO_SWEEPS.items() for v in vals]
    plan += [(kind, "case", "case", c) for c in CASES for kind in ("csv", "photo")]
    for kind, name, p, v in plan:
        cfg = _cfg(p, v)
        for seed in (seeds if p != "case" else range(1)):  # cases: one seed each (time)
            key = _key(kind, cfg, seed)
            if key in done:
                continue
            rec = {"key": key, "sweep": name, "kind": kind, "param": p, "value": v, "seed": seed,
                   "load": os.getloadavg()[0], **run_one(kind, cfg, seed)}
            done[key] = rec
            with open(log, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
            print(f"{kind:5s} {p}={_fmt(v)} seed {seed}: "
                  + (f"alpha error {100 * rec['rel_error']:+.3f} %, covers {rec['covers']}, "
                     f"{rec['wall_s']:.1f} s wall / {rec['cpu_s']:.1f} s CPU" if "error" not in rec
                     else f"refused: {rec['error']}"), flush=True)

    rows = []
    for kind, name, p, v in plan:
        keys = {_key(kind, _cfg(p, v), seed) for seed in (seeds if p != "case" else range(1))}
        recs = [r for r in done.values() if r["key"] in keys]
        ok = [r for r in recs if "error" not in r]
        if not recs:
            continue
        rows.append((kind, p, v, len(recs), len(ok),
                     statistics.median([abs(r["rel_error"]) for r in ok]) if ok else float("nan"),
                     max([abs(r["rel_error"]) for r in ok]) if ok else float("nan"),
                     sum(r["covers"] for r in ok), sum(r["piece_ok"] for r in ok),
                     statistics.median([r["wall_s"] for r in recs]), statistics.median([r["cpu_s"] for r in recs]),
                     statistics.median([r.get("rms_px", float("nan")) for r in ok]) if ok else float("nan"),
                     max(r["load"] for r in recs)))
    lines = ["# drod fit on synthetic data (from `python tools/bench_fit.py`)", "",
             f"Base case: n = {BASE['n']:g}, alpha = {BASE['alpha']:g}, L = 600 mm, d = 1.75 mm, "
             f"{BASE['px_per_mm']:g} px/mm, tilt 3 deg, CSV noise {BASE['noise']:g} px, photo sensor noise "
             f"{BASE['photo_noise']:g} grey levels + JPEG 85; one factor varied at a time; scale fitted "
             "(not given). Medians over seeds.", "",
             f"Machine: {platform.machine()}, {os.cpu_count()} cores, shared (load average up to the last "
             "column); wall and CPU per fit, reference branch included.", "",
             "| input | varied | value | fits | median abs alpha error | max | interval covers truth | right piece "
             "| rms (px) | wall (s) | CPU (s) | load |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind, p, v, nr, nok, med, mx, cov, pc, wall, cpu, rms, load in rows:
        lines.append(f"| {kind} | {p} | {_fmt(v)} | {nok}/{nr} | {100 * med:.3f} % | {100 * mx:.3f} % | {cov}/{nok} | "
                     f"{pc}/{nok} | {rms:.3g} | {wall:.1f} | {cpu:.1f} | {load:.1f} |")
    (OUT / "bench.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {OUT}/bench.md, {log}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
