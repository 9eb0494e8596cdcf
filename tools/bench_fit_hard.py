"""The hard benchmark of `drod fit` (issue 18, item 6): photos from an independent renderer.

Renders the benchmark set (tests/photoreal, deterministic from seeds 1000+) into a directory,
runs `drod fit` on each photo (and on the format variants of four of them) as a user would --
the flags from the photo's JSON, `--out` per photo -- one subprocess at a time, and records per
photo: exit code, fitted alpha against the truth (within 1 %; 2 % with camera pitch), the right
stable piece, whether the 95 % interval covers the truth, wall and CPU time (os.wait4's rusage
of that child), peak RSS. Writes results/fit/hard.jsonl (one line per fit, as obtained) and
results/fit/hard.md (per condition and overall, with the Done-when targets of issue 18).

    python tools/bench_fit_hard.py [--photos DIR] [--timeout 25] [--only NAME...]

A fit running past ``--timeout`` seconds (or past ``--rss-cap-gb``) is killed and recorded as
such: the Done-when limit is 20 s (40 s at 24 Mpx), so a killed fit fails it either way.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # the renderer lives beside the tests it serves

from photoreal.cases import hard_set  # noqa: E402
from photoreal.photo import render_photo  # noqa: E402

VARIANT_FILES = {"exif": "-exif.jpg", "png16": "-16bit.png", "rgba": "-rgba.png",
                 "inverted": "-inverted.png"}


def render_all(photos: Path, specs, *, log=print):
    photos.mkdir(parents=True, exist_ok=True)
    for sp in specs:
        j = photos / f"{sp.name}.json"
        if j.exists():
            continue
        t = time.time()
        render_photo(sp, photos / sp.name)
        log(f"rendered {sp.name} ({time.time() - t:.1f} s)")


def entries(photos: Path, specs):
    """(entry name, photo path, metadata, variant or None) for every photo and variant."""
    out = []
    for sp in specs:
        meta = json.loads((photos / f"{sp.name}.json").read_text())
        out.append((sp.name, photos / meta["photo"], meta, None))
        for v in meta.get("files", {}):
            out.append((f"{sp.name}:{v}", photos / meta["files"][v], meta, v))
    return out


def _rss_kb(pid):
    """The child's own peak RSS so far (VmHWM, kB): the high-water mark of its memory since
    exec. Not wait4's ru_maxrss: a forked child inherits this process's high-water mark, so
    after the benchmark rendered a 24 Mpx photo itself every fit read ~1.2 GB (measured: a
    `python -c pass` child of a 1.2 GB parent reports 1170 MB there, 25 MB otherwise)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _cpu_s(pid):
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def run_fit(photo: Path, flags, out_dir: Path, *, timeout, rss_cap_kb, cpu_cap=None):
    """Run `python -m drod fit` once; returns a dict of exit code, times, RSS, last line."""
    # the console script a user runs (drod has no __main__), from this interpreter's venv
    cmd = [str(Path(sys.executable).parent / "drod"), "fit", str(photo), *flags, "--out",
           str(out_dir), "--quiet"]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True)
    killed, peak = None, 0
    # read the pipes in threads so a chatty child never blocks
    import threading
    bufs = {"out": b"", "err": b""}

    def pump(name, f):
        bufs[name] = f.read()

    th = [threading.Thread(target=pump, args=("out", p.stdout)),
          threading.Thread(target=pump, args=("err", p.stderr))]
    for t in th:
        t.start()
    while True:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        peak = max(peak, _rss_kb(p.pid))
        el = time.perf_counter() - t0
        if el > timeout and killed is None:
            killed = f"timeout > {timeout:g} s"
            os.killpg(p.pid, signal.SIGKILL)
        elif cpu_cap is not None and killed is None and _cpu_s(p.pid) > cpu_cap:
            killed = f"CPU > {cpu_cap:g} s"
            os.killpg(p.pid, signal.SIGKILL)
        elif peak > rss_cap_kb and killed is None:
            killed = f"RSS > {rss_cap_kb / 1e6:.1f} GB"
            os.killpg(p.pid, signal.SIGKILL)
        time.sleep(0.1)
    wall = time.perf_counter() - t0
    for t in th:
        t.join()
    p.returncode = os.waitstatus_to_exitcode(status)
    text = (bufs["out"] + bufs["err"]).decode(errors="replace").strip().splitlines()
    return {
        "exit": p.returncode, "killed": killed, "wall_s": round(wall, 2),
        "cpu_s": round(ru.ru_utime + ru.ru_stime, 2),
        # the last VmHWM polled (every 0.1 s; it only grows): a peak in the last 0.1 s of a fit
        # is missed (the photo's decode and extraction, where the peak is, come first)
        "peak_rss_mb": round(peak / 1024, 1),
        "last_line": text[-1] if text else "",
        "n_lines": len(text),
    }


def judge(meta, res, out_dir: Path):
    """Compare fit.json with the truth."""
    alpha = float(meta["alpha"])
    tol = 0.02 if meta.get("pitch") else 0.01
    r = dict(res)
    r["alpha_true"] = alpha
    r["piece_true"] = int(meta["stable_piece"])
    r["tolerance"] = tol
    fj = out_dir / "fit.json"
    r["success"] = res["exit"] == 0 and fj.exists()
    r["extraction_png"] = (out_dir / "extraction.png").exists()
    r["clean_refusal"] = (res["exit"] == 2 and res["killed"] is None
                          and "extraction.png" in res["last_line"])
    if r["success"]:
        f = json.loads(fj.read_text())
        a = float(f["alpha"])
        lo, hi = f.get("alpha_interval", [float("nan")] * 2)
        r.update(alpha_fit=a, alpha_rel_err=(a - alpha) / alpha,
                 piece_fit=int(f["stable_piece"]),
                 interval=[lo, hi])
        r["within"] = abs(a - alpha) / alpha <= tol
        r["within_1pct"] = abs(a - alpha) / alpha <= 0.01
        r["within_2pct"] = abs(a - alpha) / alpha <= 0.02
        r["right_piece"] = r["piece_fit"] == r["piece_true"]
        r["covers"] = bool(lo <= alpha <= hi)
        r["wrong_piece_success"] = not r["right_piece"]
    else:
        r.update(within=False, within_1pct=False, within_2pct=False, right_piece=False,
                 covers=False, wrong_piece_success=False)
    r["good"] = bool(r["within"] and r["right_piece"])
    return r


def _pct(k, n):
    return f"{k}/{n} ({100.0 * k / n:.0f} %)" if n else "-"


def _median(x):
    x = sorted(x)
    if not x:
        return float("nan")
    m = len(x) // 2
    return x[m] if len(x) % 2 else 0.5 * (x[m - 1] + x[m])


def _caps(args):
    cpu = f"{args.cpu_cap:g} s CPU, " if args.cpu_cap is not None else ""
    cpu24 = f"{args.cpu_cap_24mpx:g} s CPU, " if args.cpu_cap_24mpx is not None else ""
    return (f"{cpu}{args.timeout:g} s wall ({cpu24}{args.timeout_24mpx:g} s wall at 24 Mpx), "
            f"{args.rss_cap_gb:g} GB RSS")


def summarise(rows, *, label, load, caps="20 s CPU, 150 s wall (40 s CPU, 300 s wall at 24 Mpx), 6 GB RSS"):
    lines = [
        "# `drod fit` on the hard benchmark (independent renderer)",
        "",
        f"Fit under test: {label}. Machine: {platform.node()}, {os.cpu_count()} cores, "
        f"load average at start {load[0]:.2f} / end {load[1]:.2f} (shared by other jobs: "
        "absolute times are inflated accordingly). Photos from `tests/photoreal` (a renderer "
        "written without reading `drod.fit`: a shaded 3D tube lit from one side, its cast "
        "shadow, the clamp block, textured / coloured backgrounds, clutter, camera pitch by a "
        "homography, blur, noise, JPEG), truth from its own solve_bvp continuation. Reproduce: "
        "`python tools/bench_fit_hard.py` (renders into `--photos`, default "
        "/work/wt/photos-hard, then fits each photo one at a time).",
        "",
        "A fit counts as **good** when it exits 0 with alpha within 1 % of the truth (2 % for "
        "photos with camera pitch) and the right stable piece. A **clean refusal** is exit 2 "
        f"with one line naming `extraction.png`. Killed: past one of the run's caps (this run: "
        f"{caps}); a killed fit fails every target. Wall times "
        "are inflated by the load (CPU is the better guide to an idle machine).",
        "",
    ]
    n = len(rows)
    good = sum(r["good"] for r in rows)
    covers = sum(r["covers"] for r in rows)
    refusals = sum(r["clean_refusal"] for r in rows)
    wrong = sum(r["wrong_piece_success"] for r in rows)
    walls = [r["wall_s"] for r in rows]
    small = [r["wall_s"] for r in rows if "24mpx" not in r["tags"]]
    big = [r for r in rows if "24mpx" in r["tags"]]
    twins = {r["name"]: r for r in rows if r["variant"] is None}
    var = [r for r in rows if r["variant"]]
    var_ok = sum(1 for r in var if r["good"] == twins.get(r["twin"], {}).get("good")
                 and (not r["good"] or abs(r["alpha_fit"] - twins[r["twin"]]["alpha_fit"])
                      <= 1e-3 * r["alpha_true"]))

    def inside(a, b):  # a's alpha in b's 95 % interval and b's in a's: no difference the fits can see
        return b["interval"][0] <= a["alpha_fit"] <= b["interval"][1] and a["interval"][0] <= b["alpha_fit"] <= a["interval"][1]

    var_stat = sum(1 for r in var if r["good"] == twins.get(r["twin"], {}).get("good")
                   and (not r["good"] or inside(r, twins[r["twin"]])))
    lines += [
        "## Overall against the Done-when targets of issue 18",
        "",
        "| target | measured |",
        "|---|---|",
        f"| >= 95 % good (alpha within 1 % / 2 % with pitch, right piece) | {_pct(good, n)} |",
        f"| 95 % interval covers the truth in >= 90 % | {_pct(covers, n)} |",
        f"| every other photo a clean refusal | {_pct(refusals, n - good)} of the "
        f"{n - good} others |",
        f"| no wrong stable piece reported as a success | {wrong} |",
        f"| <= 20 s wall per fit up to 4 Mpx | max {max(small):.1f} s, "
        f"{sum(w > 20 for w in small)} over 20 s |",
        f"| median <= 8 s up to 4 Mpx | median {_median(small):.1f} s |",
        "| 24 Mpx photo: <= 40 s and < 2 GB | " + ("; ".join(
            f"{r['wall_s']:.1f} s, {r['peak_rss_mb']:.0f} MB peak RSS, exit {r['exit']}"
            + (f" ({r['killed']})" if r["killed"] else "") for r in big) or "-") + " |",
        f"| EXIF / 16-bit / RGBA / inverted variants fit like their twins | "
        f"{var_ok}/{len(var)} (same verdict, alpha within 0.1 %); {var_stat}/{len(var)} (same verdict, each "
        "alpha inside the other's 95 % interval) |",
        "",
        f"All {n} fits: exit 0 in {sum(r['exit'] == 0 for r in rows)}, exit 2 in "
        f"{sum(r['exit'] == 2 for r in rows)}, killed in {sum(bool(r['killed']) for r in rows)}; "
        f"within 1 % {sum(r['within_1pct'] for r in rows)}, within 2 % "
        f"{sum(r['within_2pct'] for r in rows)}; wall median {_median(walls):.1f} s, CPU median "
        f"{_median([r['cpu_s'] for r in rows]):.1f} s; peak RSS max "
        f"{max(r['peak_rss_mb'] for r in rows):.0f} MB.",
        "",
        "## Per condition",
        "",
        "A photo counts under each of its tags (its condition template, `snapped` for pieces "
        ">= 1, `bistable` where two stable states coexist at its alpha, the variant's name).",
        "",
        "| condition | photos | good | within 1 % | within 2 % | right piece | covers | clean "
        "refusal | wall median / max (s) | CPU median (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    tags = sorted({t for r in rows for t in r["tags"]})
    for t in tags:
        rs = [r for r in rows if t in r["tags"]]
        k = len(rs)
        lines.append(
            f"| {t} | {k} | {sum(r['good'] for r in rs)} | {sum(r['within_1pct'] for r in rs)} | "
            f"{sum(r['within_2pct'] for r in rs)} | {sum(r['right_piece'] for r in rs)} | "
            f"{sum(r['covers'] for r in rs)} | {sum(r['clean_refusal'] for r in rs)} | "
            f"{_median([r['wall_s'] for r in rs]):.1f} / {max(r['wall_s'] for r in rs):.1f} | "
            f"{_median([r['cpu_s'] for r in rs]):.1f} |")
    lines += ["", "## Per photo", "",
              "| photo | n | alpha | piece | exit | alpha fit (err) | piece fit | covers | wall "
              "/ CPU (s) | RSS (MB) | last line |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        fit = (f"{r['alpha_fit']:.4g} ({100 * r['alpha_rel_err']:+.2f} %)" if r["success"]
               else "-")
        last = r["last_line"].replace("|", "/")[:110]
        if r["killed"]:
            last = f"killed: {r['killed']}"
        lines.append(
            f"| {r['name']} | {r['n']:g} | {r['alpha_true']:g} | {r['piece_true']} | "
            f"{r['exit']} | {fit} | {r.get('piece_fit', '-')} | {'yes' if r['covers'] else 'no'}"
            f" | {r['wall_s']:.1f} / {r['cpu_s']:.1f} | {r['peak_rss_mb']:.0f} | {last} |")
    return "\n".join(lines) + "\n"


def fit_entry(name, photo, meta, variant, spec, fits: Path, args):
    """Fit one photo (or variant) into its own output directory and judge it."""
    out_dir = fits / name.replace(":", "-")
    if out_dir.exists():
        for f in out_dir.iterdir():
            if f.is_file():
                f.unlink()
    big = "24mpx" in spec.tags
    res = run_fit(photo, meta["flags"], out_dir,
                  timeout=args.timeout_24mpx if big else args.timeout,
                  rss_cap_kb=args.rss_cap_gb * 1e6,
                  cpu_cap=args.cpu_cap_24mpx if big else args.cpu_cap)
    r = judge(meta, res, out_dir)
    tags = list(spec.tags) + ([variant] if variant else [])
    if meta.get("pitch"):
        tags.append("pitch")
    r.update(name=name, twin=spec.name, variant=variant, photo=photo.name, n=meta["n"],
             tags=sorted(set(tags)), image_size=meta["image_size"], width_px=meta["width_px"])
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=Path, default=Path("/work/wt/photos-hard"))
    ap.add_argument("--results", type=Path, default=ROOT / "results" / "fit")
    ap.add_argument("--timeout", type=float, default=25.0,
                    help="wall seconds per fit before it is killed (Done-when limit: 20)")
    ap.add_argument("--timeout-24mpx", type=float, default=45.0,
                    help="the same for the 24 Mpx photo (Done-when limit: 40)")
    ap.add_argument("--rss-cap-gb", type=float, default=6.0,
                    help="kill a fit past this RSS (Done-when limit: 2 GB; the machine is shared)")
    ap.add_argument("--label", default="today's main (PYTHONPATH)")
    ap.add_argument("--seed-base", type=int, default=1000,
                    help="photo seeds from this (1000: the benchmark; another: a fresh, held-out set)")
    ap.add_argument("--shift", type=int, default=0,
                    help="cycle the condition templates from this index (a fresh set: each state under other conditions)")
    ap.add_argument("--only", nargs="*", help="entry names (prefixes) to run")
    ap.add_argument("--render-only", action="store_true")
    ap.add_argument("--resume", action="store_true",
                    help="keep the fits already in hard.jsonl and run the others")
    ap.add_argument("--cpu-cap", type=float, default=None,
                    help="kill a fit past this many CPU seconds (on a loaded machine the wall "
                         "cap alone would kill fits that are fast on an idle one)")
    ap.add_argument("--cpu-cap-24mpx", type=float, default=None)
    ap.add_argument("--summarise-only", action="store_true",
                    help="write hard.md from hard.jsonl (e.g. after an interrupted run)")
    args = ap.parse_args(argv)
    if args.seed_base < 0 or args.shift < 0:
        ap.error(f"--seed-base and --shift must be >= 0, got {args.seed_base} and {args.shift}")
    if args.summarise_only:
        jl = args.results / "hard.jsonl"
        rows = [json.loads(x) for x in jl.read_text().splitlines() if x.strip()]
        la = os.getloadavg()[0]
        (args.results / "hard.md").write_text(summarise(rows, label=args.label, load=(la, la), caps=_caps(args)))
        return 0
    specs = hard_set(seed_base=args.seed_base, shift=args.shift)
    if args.only:
        specs = [s for s in specs if any(s.name.startswith(o.split(":")[0]) for o in args.only)]
    if args.render_only:
        render_all(args.photos, specs)
        return 0
    fits = args.photos / "fits"
    args.results.mkdir(parents=True, exist_ok=True)
    jl = args.results / "hard.jsonl"
    load0 = os.getloadavg()
    rows = []
    if args.resume and jl.exists():
        rows = [json.loads(x) for x in jl.read_text().splitlines() if x.strip()]
    done = {r["name"] for r in rows}
    with jl.open("a" if args.resume else "w") as fh:
        for sp in specs:
            render_all(args.photos, [sp])  # each photo rendered just before its fit
            for name, photo, meta, variant in entries(args.photos, [sp]):
                if name in done:
                    continue
                r = fit_entry(name, photo, meta, variant, sp, fits, args)
                rows.append(r)
                fh.write(json.dumps(r) + "\n")
                fh.flush()
                print(f"{name}: exit {r['exit']} {'good' if r['good'] else 'bad'} "
                      f"{r.get('alpha_fit', '-')} vs {r['alpha_true']} wall {r['wall_s']} s "
                      f"{r['killed'] or ''} {r['last_line'][:80]}", flush=True)
    md = summarise(rows, label=args.label, load=(load0[0], os.getloadavg()[0]), caps=_caps(args))
    (args.results / "hard.md").write_text(md)
    print(md.split("## Per condition")[0])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
