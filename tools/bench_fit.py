"""Benchmark of drod fit on synthetic data: alpha error, interval coverage and time against the
noise level, the pixel scale and the fraction of the centreline hidden (CSV input), and against
sensor noise and pixel scale for photos.

    python tools/bench_fit.py [--seeds 3] [--quick]
    python tools/bench_fit.py --coverage [--seeds 12] [--photo-seeds 6] [--label NAME]
    python tools/bench_fit.py --driver PHOTO.json... [--cache DIR]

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


# --- interval coverage (issue 18: the 95 % interval must cover the truth in >= 90 %) -----------
# (1) digitised centrelines whose noise is correlated along the curve, as an extraction's is:
# white noise smoothed by a Gaussian of COV_CORR points (2 px apart), scaled to COV_AMP px, scale
# given; (2) photos from the independent renderer tests/photoreal at seeds 3000+ (a new texture,
# lighting, noise and shadow draw each), extracted by drod's front end, scale given
COV_CASES = [(2.0, 60.0, 0), (1.5, 15.0, 0), (3.0, 400.0, 1)]
COV_CORR, COV_AMP = 20.0, 0.5
COV_PHOTOS = [  # (name, n, alpha, piece, PhotoSpec keywords)
    ("wood", 1.5, 45.0, 0, dict(filament="red", background="wood", gradient=0.2)),
    ("gradient-shadow", 2.0, 60.0, 0, dict(filament="blue", background="white-wall", gradient=0.45,
                                          shadow_mm=3.0)),
    ("paper", 2.0, 100.0, 0, dict(filament="black", background="paper", gradient=0.2)),
]


def _coverage_record(res, alpha):
    lo, hi = res.alpha_interval
    plo, phi = res.profile_interval
    return {"alpha": res.alpha, "err": res.alpha - alpha, "interval": [lo, hi], "profile": [plo, phi],
            "covers": bool(lo <= alpha <= hi), "profile_covers": bool(plo <= alpha <= phi),
            "jackknife_sd": res.jackknife_sd, "tau": res.tau}


def coverage_csv(seed, n, alpha, piece):
    import numpy as np
    from scipy.ndimage import gaussian_filter1d

    from drod.fit import Centreline, fit_centreline
    from drod.fit.synthetic import SyntheticFilament, digitised_points, model_solution

    spec = SyntheticFilament(n=n, alpha=alpha, piece=piece)
    pts, _ = digitised_points(spec, model_solution(spec), noise_px=0.0, seed=seed)
    w = gaussian_filter1d(np.random.default_rng(1000 + seed).standard_normal(pts.shape), COV_CORR, axis=0,
                          mode="nearest")
    pts = pts + COV_AMP * w / w.std(axis=0)
    c0 = time.process_time()
    res = fit_centreline(Centreline.from_ordered(pts), n, k_px_per_length=spec.length_mm * spec.px_per_mm)
    return {**_coverage_record(res, alpha), "cpu_s": time.process_time() - c0}


def coverage_photo(seed, name, n, alpha, piece, kw, cache: Path):
    import sys

    import numpy as np

    from drod.fit import Centreline, fit_centreline

    f = cache / f"{name}-{seed}.npz"
    if not f.exists():
        sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
        from photoreal.photo import PhotoSpec, render_photo

        from drod.fit.image import extract_centreline
        from drod.fit.photo import read_photo

        cache.mkdir(parents=True, exist_ok=True)
        _, meta = render_photo(PhotoSpec(f"cov-{name}", seed, n, alpha, piece, **kw), cache / f"{name}-{seed}")
        ex = extract_centreline(read_photo(cache / meta["photo"]))  # the JPEG as written
        if not ex.success:
            return {"error": ex.message}
        cache.mkdir(parents=True, exist_ok=True)
        np.savez(f, points=ex.centreline.points, segment=ex.centreline.segment,
                 k=meta["length_mm"] / meta["mm_per_px"])
    z = np.load(f)
    c0 = time.process_time()
    try:
        res = fit_centreline(Centreline(z["points"], z["segment"]), n, k_px_per_length=float(z["k"]))
    except ValueError as exc:
        return {"error": str(exc)}
    return {**_coverage_record(res, alpha), "cpu_s": time.process_time() - c0}


def coverage(seeds: int, label: str, cache: Path, photo_seeds: int) -> int:
    import numpy as np

    log = OUT / "bench-coverage.jsonl"
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            rec = json.loads(line)
            done[rec["key"]] = rec
    plan = [("csv", f"n={n:g} a={a:g} piece {p}", seed, (n, a, p)) for n, a, p in COV_CASES for seed in range(seeds)]
    plan += [("photo", nm, 3000 + seed, (nm, n, a, p, kw)) for nm, n, a, p, kw in COV_PHOTOS
             for seed in range(photo_seeds)]
    for kind, case, seed, args in plan:
        key = json.dumps({"label": label, "kind": kind, "case": case, "seed": seed})
        if key in done:
            continue
        rec = coverage_csv(seed, *args) if kind == "csv" else coverage_photo(seed, *args, cache)
        rec.update({"key": key, "label": label, "kind": kind, "case": case, "seed": seed,
                    "truth": args[1] if kind == "csv" else args[2], "load": os.getloadavg()[0]})
        done[key] = rec
        with open(log, "a") as fh:
            fh.write(json.dumps(rec) + "\n")
        print(f"{label} {kind} {case} seed {seed}: " + (f"err {rec['err']:+.4g}, covers {rec['covers']} "
              f"(profile {rec['profile_covers']})" if "error" not in rec else f"refused: {rec['error']}"), flush=True)
    labels = sorted({r["label"] for r in done.values()})
    lines = ["# Interval coverage of drod fit (from `python tools/bench_fit.py --coverage`)", "",
             f"CSV: n, alpha as listed, digitised every 2 px with noise correlated along the curve (white noise "
             f"smoothed by a Gaussian of {COV_CORR:g} points, {COV_AMP:g} px RMS per coordinate), scale given. "
             "Photo: the independent renderer tests/photoreal at seeds 3000+ (each seed a new draw of texture, "
             "lighting, shadow and noise), drod's extraction, scale given. `scatter / implied` is the RMS error "
             "of alpha over the seeds against the median interval half-width / 1.96 (1 = an honest interval, "
             "> 1 too narrow).", "",
             f"Machine: {platform.machine()}, {os.cpu_count()} cores, shared.", "",
             "| code | input | case | fits | covers (95 %) | profile alone covers | RMS error | scatter / implied "
             "| profile scatter / implied | median tau |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for lab in labels:
        for kind, case in dict.fromkeys((k, c) for k, c, _, _ in plan):
            recs = [r for r in done.values() if r["label"] == lab and r["kind"] == kind and r["case"] == case]
            ok = [r for r in recs if "error" not in r]
            if not recs:
                continue
            if not ok:
                lines.append(f"| {lab} | {kind} | {case} | 0/{len(recs)} | - | - | - | - | - | - |")
                continue
            err = np.array([r["err"] for r in ok])
            half = np.median([(r["interval"][1] - r["interval"][0]) / 2 for r in ok])
            phalf = np.median([(r["profile"][1] - r["profile"][0]) / 2 for r in ok])
            rms = float(np.sqrt(np.mean(err ** 2)))
            lines.append(f"| {lab} | {kind} | {case} | {len(ok)}/{len(recs)} | {sum(r['covers'] for r in ok)}/{len(ok)} "
                         f"| {sum(r['profile_covers'] for r in ok)}/{len(ok)} | {rms:.3g} "
                         f"| {rms / (half / 1.96):.2f} | {rms / (phalf / 1.96):.2f} "
                         f"| {np.median([r['tau'] for r in ok]):.3g} |")
    (OUT / "bench-coverage.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def driver(metas, cache: Path) -> int:
    """The fit's driver alone (fit_centreline, scale given) on photos of tests/photoreal (their
    .json beside them: truth and the drod fit flags), each extracted once and cached in
    ``cache``: one line per photo, CPU and wall of the driver, alpha, interval, coverage. Run it
    with PYTHONPATH on two trees, alternating photo by photo, to compare them."""
    import numpy as np

    from drod.fit import Centreline, fit_centreline

    cache.mkdir(parents=True, exist_ok=True)
    for mp in metas:
        meta = json.loads(Path(mp).read_text())
        f = cache / f"{meta['name']}.npz"
        if not f.exists():
            from drod.fit.image import extract_centreline
            from drod.fit.photo import read_photo

            ex = extract_centreline(read_photo(Path(mp).parent / meta["photo"]))
            if not ex.success:
                print(f"{meta['name']}: extraction refused: {ex.message}", flush=True)
                continue
            np.savez(f, points=ex.centreline.points, segment=ex.centreline.segment)
        z = np.load(f)
        fl = meta["flags"]
        k = float(fl[fl.index("--length-mm") + 1]) / float(fl[fl.index("--mm-per-px") + 1])
        c0, w0 = time.process_time(), time.perf_counter()
        try:
            r = fit_centreline(Centreline(z["points"], z["segment"]), meta["n"], k_px_per_length=k)
            lo, hi = r.alpha_interval
            a = meta["alpha"]
            line = (f"alpha {r.alpha:.5g} err {100 * (r.alpha / a - 1):+.2f} % [{lo:.5g}, {hi:.5g}] covers "
                    f"{lo <= a <= hi} piece {r.piece}/{meta['stable_piece']} tau {r.tau:.3g}")
        except ValueError as exc:
            line = f"refused: {exc}"
        print(f"{meta['name']:42s} cpu {time.process_time() - c0:5.1f} wall {time.perf_counter() - w0:5.1f} "
              f"load {os.getloadavg()[0]:.1f} {line}", flush=True)
    return 0


def _fmt(v):
    return "n={:g} a={:g} piece {}".format(*v) if isinstance(v, (tuple, list)) else f"{v:g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="one seed, CSV sweeps only")
    ap.add_argument("--coverage", action="store_true",
                    help="interval coverage over many seeds (results/fit/bench-coverage.md) instead of the sweeps")
    ap.add_argument("--photo-seeds", type=int, default=6, help="--coverage: seeds per photoreal condition")
    ap.add_argument("--label", default="this tree", help="--coverage: the code's name in the table")
    ap.add_argument("--cache", type=Path, default=Path("out/bench-coverage"),
                    help="--coverage: extracted centrelines of the photoreal photos (reused)")
    ap.add_argument("--driver", nargs="+", metavar="PHOTO.json", default=None,
                    help="time the fit's driver alone on these photoreal photos (extracted once into --cache)")
    a = ap.parse_args(argv)
    if a.driver:
        return driver(a.driver, a.cache)
    if a.coverage:
        OUT.mkdir(parents=True, exist_ok=True)
        return coverage(a.seeds, a.label, a.cache, a.photo_seeds)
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
