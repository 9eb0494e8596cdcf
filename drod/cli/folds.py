"""``drod folds --n-min A --n-max B [--out DIR]``: the fold map over the winding number n.

Follows every fold of the branch from the rest shape through the (n, alpha) plane (a two-parameter
continuation of the minimally augmented fold system, :mod:`drod.reference.foldmap`), locates the
cusps where fold pairs are born or die and confirms each by ``compute_branch`` either side.

Writes into DIR (default ``out/folds-n{A}-{B}``):

* ``folds_vs_n.csv``: one row per point of every fold curve, ``n, alpha, kind, fold_index`` (kind
  upper / lower / cusp; fold_index = position in branch order at that n, 0 = first fold from the
  rest shape), then ``curve, point, tip_angle, clamp_curvature``;
* ``cusps.json``: every cusp, ``n, alpha, kind`` (birth / death), ``confirmed`` and the fold alphas
  compute_branch finds near it at n -/+ ``confirm_dn`` (``folds_below`` / ``folds_above``);
* ``fold_counts.json``: the number of folds at every integer and half-integer n of the window,
  beside the seed's rule 2(n - 1);
* ``foldmap.png``: the figure (see :func:`drod.plots.foldmap_figure`);
* with ``--out-of-plane [--poisson NU]`` (issue 22): ``out_of_plane.json``, the curve in (n, alpha)
  where the state connected to the rest shape loses out-of-plane stability (and, past the curve's
  turn in n, regains it on the same piece), followed by continuation of the onset system
  (drod.reference.out_of_plane.compute_onset_map) up to alpha = 60 n_max; each point carries
  ``in_plane_stable`` (only there is it a planar-stable state's onset); drawn on foldmap.png;
* ``work/``: each seed branch's folds and each fold curve, written as soon as it is computed;
  ``--resume`` reads them back instead of recomputing (same numbers as an uninterrupted run);
  ``work/meta.json`` records the settings and the drod and Warp versions: a store of other
  settings or other code is refused (one line), never resumed.

Before any work: DIR is claimed (drod.cli.outdir: a file, read-only, busy or holding another
run's results is refused; --force replaces another run's results) and the map's cost is checked
(drod.cli.limits.check_fold_map: at most MAX_SEEDS seeds, a window whose top the reference can
resolve). Ctrl-C ends the run with one line and exit status 130, keeping what work/ holds for
--resume; the worker processes ignore SIGINT and die with the main process (even kill -9).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import time
from pathlib import Path

from drod.cli.main import number_arg

_CSV_COLUMNS = ("n", "alpha", "kind", "fold_index", "curve", "point", "tip_angle", "clamp_curvature")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n-min", required=True, metavar="A", help="smallest winding number (real > 0)")
    parser.add_argument("--n-max", required=True, metavar="B", help="largest winding number (real > A)")
    parser.add_argument("--out", default=None, metavar="DIR", help="output directory (default out/folds-n{A}-{B})")
    parser.add_argument("--resume", action="store_true",
                        help="reuse the seeds, curves and confirmations already in DIR/work")
    parser.add_argument("--workers", default=None, metavar="K",
                        help="worker processes (default: min(2, CPUs)); results do not depend on it")
    parser.add_argument("--seed-spacing", default=None, metavar="DN",
                        help="compute_branch seeds every DN in n (default 1, plus both ends)")
    parser.add_argument("--no-confirm", action="store_true",
                        help="skip the confirmation of each cusp by compute_branch either side")
    parser.add_argument("--no-figure", action="store_true", help="do not draw foldmap.png")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--out-of-plane", action="store_true",
                        help="also the curve where the rest-connected state loses out-of-plane stability "
                             "(out_of_plane.json, drawn on foldmap.png)")
    parser.add_argument("--poisson", default=None, metavar="NU",
                        help="Poisson's ratio for --out-of-plane, in [0, 0.5] (default 0.35)")
    from drod.cli.outdir import add_force_flag

    add_force_flag(parser)


def _integer(text, name: str) -> int:
    try:
        v = int(text)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive integer, got {text!r}") from None
    if v < 1:
        raise ValueError(f"{name} must be a positive integer, got {text!r}")
    return v


def write_outputs(fmap, out: Path, *, figure: bool = True, extra: dict | None = None, onset_map=None) -> None:
    """folds_vs_n.csv, cusps.json, fold_counts.json (and foldmap.png) of ``fmap`` into ``out``."""
    from drod.reference.foldmap import seed_rule

    out.mkdir(parents=True, exist_ok=True)
    rows = fmap.rows()
    tmp = out / "folds_vs_n.csv.tmp"
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(_CSV_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    tmp.replace(out / "folds_vs_n.csv")
    (out / "cusps.json").write_text(json.dumps([c.to_json() for c in fmap.cusps], indent=2) + "\n")
    counts = []
    k0, k1 = math.ceil(2 * fmap.n_min), math.floor(2 * fmap.n_max)
    for k in range(k0, k1 + 1):
        n = k / 2
        if any(abs(n - c.n) < 1e-9 for c in fmap.cusps):
            continue  # at a cusp the count is not defined
        row = {"n": n, "folds": fmap.fold_count(n)}
        if k % 2 == 0:
            row["seed_rule"] = seed_rule(n)
        counts.append(row)
    summary = {"n_min": fmap.n_min, "n_max": fmap.n_max, "n_nodes": fmap.n_nodes, "curves": len(fmap.curves),
               "seeds": {repr(k): v for k, v in fmap.seeds.items()}, "fold_counts": counts}
    if extra:
        summary.update(extra)
    (out / "fold_counts.json").write_text(json.dumps(summary, indent=2) + "\n")
    if onset_map is not None:
        (out / "out_of_plane.json").write_text(json.dumps(onset_map.to_json(), indent=1) + "\n")
    if figure:
        from drod import plots

        plots.foldmap_figure(fmap, out / "foldmap.png",
                             onset_curves=None if onset_map is None else onset_map.curves)


def run(args) -> int:
    from drod.cli.outdir import claim

    n_min = number_arg(args.n_min, "--n-min")
    n_max = number_arg(args.n_max, "--n-max")
    if not n_min < n_max:
        raise ValueError(f"--n-min must be below --n-max, got {n_min:g} and {n_max:g}")
    workers = min(2, os.cpu_count() or 1) if args.workers is None else _integer(args.workers, "--workers")
    spacing = number_arg(args.seed_spacing, "--seed-spacing")
    out = Path(args.out) if args.out is not None else Path(f"out/folds-n{n_min:g}-{n_max:g}")
    poisson = None
    if args.poisson is not None and not args.out_of_plane:
        raise ValueError("--poisson is only used with --out-of-plane")
    if args.out_of_plane:
        from drod.reference.out_of_plane import DEFAULT_POISSON, check_poisson

        poisson = DEFAULT_POISSON if args.poisson is None else check_poisson(
            number_arg(args.poisson, "--poisson", allow_zero=True))
    # the directory first: its refusals need no numerical import (seed_spacing None: the default)
    claim(out, command="folds", arguments={"n_min": n_min, "n_max": n_max, "seed_spacing": spacing,
                                           "confirm": not args.no_confirm},
          owned=("folds_vs_n.csv*", "cusps.json", "fold_counts.json", "foldmap.png", "out_of_plane.json", "work"),
          force=args.force, resume=args.resume)

    from drod.cli.limits import check_fold_map

    if spacing is not None:  # the seeds' count first: that refusal needs no numerical import
        check_fold_map(n_min, n_max, seed_spacing=spacing)

    from drod.reference.foldmap import FoldMapParams, compute_fold_map

    prm = FoldMapParams() if spacing is None else FoldMapParams(seed_spacing=spacing)
    check_fold_map(n_min, n_max, seed_spacing=prm.seed_spacing)  # what cannot finish: refused now
    work = out / "work"
    if work.exists() and not args.resume:
        shutil.rmtree(work)

    t0, c0 = time.perf_counter(), time.process_time()

    def observer(event, info):
        if args.quiet:
            return
        dt = time.perf_counter() - t0
        if event == "seed":
            print(f"[{dt:7.1f} s] seed n = {info['n']:g}: {info['folds']} folds", flush=True)
        elif event == "curve":
            print(f"[{dt:7.1f} s] fold curve {info['index']} from n = {info['n0']:g}, alpha = {info['alpha0']:.6g}: "
                  f"{info['points']} points, {info['cusps']} cusps{' (closed)' if info['closed'] else ''}",
                  flush=True)
        elif event == "cusp":
            print(f"[{dt:7.1f} s] cusp n = {info['n']:.9f}, alpha = {info['alpha']:.6f} ({info['kind']}): "
                  f"confirmed = {info['confirmed']}", flush=True)

    try:
        fmap = compute_fold_map(n_min, n_max, params=prm, store=work, confirm=not args.no_confirm,
                                workers=workers, observer=observer)
    except RuntimeError as exc:
        print(f"drod: fold map failed: {exc}", flush=True)
        return 1
    except KeyboardInterrupt:  # the workers are gone (the pool terminates them); work/ is kept
        import sys

        kept = sum(1 for p in work.glob("*.npz")) if work.is_dir() else 0
        print(f"drod: interrupted; {kept} seeds and curves kept in {work}/: the same command with --resume "
              "continues from them", file=sys.stderr, flush=True)
        return 130
    onset_map = None
    extra = {}
    if poisson is not None:
        from drod.reference.out_of_plane import compute_onset_map

        t1, c1 = time.perf_counter(), time.process_time()
        onset_map = compute_onset_map(n_min, n_max, poisson=poisson)
        extra = {"out_of_plane_wall_s": time.perf_counter() - t1, "out_of_plane_cpu_s": time.process_time() - c1}
        if not args.quiet:
            print(f"[{time.perf_counter() - t0:7.1f} s] out of plane (nu = {poisson:g}): {onset_map.message}", flush=True)
    wall = time.perf_counter() - t0
    write_outputs(fmap, out, figure=not args.no_figure, onset_map=onset_map,
                  extra={"wall_s": wall, "cpu_s_main_process": time.process_time() - c0, "workers": workers,
                         **extra})
    print(f"n in [{n_min:g}, {n_max:g}], M = {fmap.n_nodes}: {len(fmap.curves)} fold curves, "
          f"{len(fmap.cusps)} cusps, {wall:.1f} s")
    print(f"{'cusp n':>14} {'alpha':>14} {'kind':>6} confirmed")
    for c in fmap.cusps:
        print(f"{c.n:>14.9f} {c.alpha:>14.6f} {c.kind:>6} {c.confirmed}")
    print(f"wrote {out}/folds_vs_n.csv, cusps.json, fold_counts.json" + ("" if args.no_figure else ", foldmap.png")
          + ("" if onset_map is None else ", out_of_plane.json"))
    if onset_map is not None and not onset_map.success:
        print(f"drod: out-of-plane onset curve: {onset_map.message}")
        return 1
    unconfirmed = [c for c in fmap.cusps if c.confirmed is False]
    if unconfirmed:
        print(f"drod: warning: {len(unconfirmed)} cusps not confirmed by compute_branch either side")
        return 1
    return 0
