"""``drod ramp SCENARIO [--out DIR] [--resume]``: run a load-ramp scenario.

Writes equilibria.csv (as it goes), jumps.json, summary.json, ramp.png and ramp.rrd into DIR
(default ``out/<scenario name>``); prints the jumps next to the reference folds. DIR is locked for
the duration of the run (a second run into it refuses); a fresh run first removes every file drod
wrote there before (drod.ramp.output.OWNED_FILES), and nothing else.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (TOML), e.g. scenarios/quick.toml")
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default: out/<scenario name>)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in DIR from its last accepted equilibrium")
    p.add_argument("--no-rerun", action="store_true", help="do not write ramp.rrd (overrides [output] rerun)")
    p.add_argument("--no-figures", action="store_true", help="do not write ramp.png (overrides [output] figures)")
    p.add_argument("--richardson", action="store_true",
                   help="also ramp at twice the segments and extrapolate each fold to N -> infinity (overrides [detect] richardson)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table")


def _versions() -> dict:
    import numpy
    import warp

    import drod

    v = {"drod": drod.__version__, "python": platform.python_version(), "numpy": numpy.__version__, "warp": warp.__version__}
    try:
        from importlib.metadata import version

        v["rerun-sdk"] = version("rerun-sdk")
        v["matplotlib"] = version("matplotlib")
    except Exception:  # metadata missing in an unusual install: versions are informative only
        pass
    return v


def _numerics(sc, use_richardson: bool):
    """The ramp and relaxation parameters of a scenario (and --richardson)."""
    from drod.der.relax import RelaxParams
    from drod.ramp import RampParams
    from drod.ramp.check import richardson_params

    params = RampParams(path=sc.load.path, step=sc.load.step, fold_tol=sc.detect.fold_tol,
                        continuity_tol=sc.detect.continuity_tol)
    if use_richardson:
        params = richardson_params(params)  # both ramps localised finer, see RICHARDSON_LOCALISATION
    relax_kw = {k: getattr(sc.relax, k) for k in ("method", "tol", "max_iterations", "dt_factor", "damping")}
    relax_params = RelaxParams(**{k: v for k, v in relax_kw.items() if v is not None})
    return params, relax_params


def run(args) -> int:
    import dataclasses

    from drod.ramp.output import RunDirectory, safe_out_dir, scenario_fingerprint
    from drod.ramp.scenario import load_scenario

    sc = load_scenario(args.scenario)
    if sc.rod.model == "3d":  # the 3D rod's ramp (drod.rod3d): its own engine, files and figure
        from drod.cli.ramp3d import run3d

        return run3d(args, sc)
    out = Path(args.out) if args.out else safe_out_dir("out", sc.name)
    use_richardson = sc.detect.richardson or args.richardson
    params, relax_params = _numerics(sc, use_richardson)
    # every option that changes the numbers is part of the fingerprint: --resume never mixes them
    options = {"richardson": use_richardson, "ramp": dataclasses.asdict(params), "relax": dataclasses.asdict(relax_params)}
    run_dir = RunDirectory(out, fingerprint=scenario_fingerprint(sc.to_dict(), options=options), resume=args.resume)
    try:
        return _run(args, sc, out, run_dir, params, relax_params, use_richardson)
    finally:
        run_dir.close()


def _run(args, sc, out, run_dir, params, relax_params, use_richardson) -> int:
    """The run itself, while ``run_dir`` holds the output directory: only prints and writes; the
    checks and the extrapolation are the library's (drod.ramp.check)."""
    import drod.ramp as ramp_api  # run_ramp looked up at call time (tests interrupt it there)
    from drod.ramp.check import compare_jumps, reference_branch_for, reference_check, richardson_ramp

    if args.resume and run_dir.finished:
        print(f"{out}: this run is already complete (summary.json exists); nothing to resume")
        return 0

    observers = [run_dir]
    progress = None
    if not args.quiet:
        from drod.ramp.observers import ProgressBar

        progress = ProgressBar(sc.load.path, label=sc.name)
        observers.append(progress)

    branch = None
    ref_wall = 0.0
    if sc.reference.compare:
        t = time.perf_counter()
        branch = reference_branch_for(sc.load.path, sc.rod.n)
        ref_wall = time.perf_counter() - t

    recorder = None
    if sc.output.rerun and not args.no_rerun:
        from drod.ramp.observers import RerunRecorder, run_recording_id

        name = "ramp.rrd" if not args.resume else f"ramp-resumed-{run_dir.resumed_state.n_records}.rrd"
        recorder = RerunRecorder(out / name, name=sc.name, recording_id=run_recording_id(out, resume=args.resume),
                                 n=sc.rod.n, load_path=sc.load.path, branch=branch)
        observers.insert(0, recorder)  # on disk before the run directory checkpoints a step

    try:
        result = ramp_api.run_ramp(sc.rod.n, sc.rod.segments, params, relax_params=relax_params,
                                   observers=observers, resume=run_dir.resumed_state,
                                   allow_coarse=sc.rod.allow_coarse)
    finally:
        if progress is not None:
            progress.close()
        if recorder is not None:
            recorder.close()
        run_dir.close_records()

    jumps = [j.to_dict() for j in result.jumps]
    if branch is not None:
        jumps = compare_jumps(result.jumps, branch.folds, n=sc.rod.n, branch=branch)
    run_dir.write_jumps(jumps)
    if not result.success:
        print(f"drod: ramp failed: {result.message}", file=sys.stderr)
        print(f"drod: {out}/equilibria.csv holds every equilibrium accepted before the failure", file=sys.stderr)
        return 1
    rich = None
    if use_richardson:
        rich = richardson_ramp(sc.rod.n, sc.rod.segments, params, jumps, relax_params=relax_params,
                               allow_coarse=sc.rod.allow_coarse)
        if not rich.success:
            print(f"drod: {rich.message}", file=sys.stderr)
            return 1
        jumps = rich.jumps
        run_dir.write_jumps(jumps)

    # Guard: the jumps must be the ones the reference branch predicts for this load path (in
    # count, direction and order, each at a distinct fold); otherwise a fold was stepped over or a
    # spurious one found.
    check = None
    if branch is not None:
        check = reference_check(sc.load.path, branch, jumps)
        if not check.consistent:
            print(f"drod: warning: {check.message()}", file=sys.stderr)
    records = run_dir.read_records()
    totals = run_dir.run_totals(result)
    summary = {
        "scenario": sc.to_dict(),
        "versions": _versions(),
        "status": result.status,
        "message": result.message,
        "wall_s": result.wall_s,
        "reference_wall_s": ref_wall,
        "richardson_wall_s": 0.0 if rich is None else rich.wall_s,
        "resumed": bool(args.resume),
        "totals": {
            "equilibria": len(records),
            "jumps": len(jumps),
            "jumps_up": sum(j["direction"] == "up" for j in jumps),
            "jumps_down": sum(j["direction"] == "down" for j in jumps),
            "relaxations": totals["relaxations"],
            "iterations": totals["iterations"],
            "rejected_unstable": totals["rejected_unstable"],
            # of the whole run: a resumed run counts what an uninterrupted one does
        },
        "numerics": {"fold_tol": params.fold_tol, "richardson": use_richardson},
        "reference_check": None if check is None else check.to_dict(),
        "reference_folds": [] if branch is None else [
            {"alpha": f.alpha, "kind": f.kind, "clamp_curvature": f.clamp_curvature} for f in branch.folds
        ],
    }
    if rich is not None:
        summary["richardson"] = {k: v for k, v in rich.to_dict().items() if k != "jumps_fine"}
    if sc.output.figures and not args.no_figures:
        from drod.plots import plot_ramp

        plot_ramp(out / "ramp.png", records, jumps, branch=branch, title=sc.name, snaps=result.jumps)
    run_dir.write_summary(summary)
    if not args.quiet:
        _print_table(sc, out, jumps, summary)
    return 0


def _print_table(sc, out, jumps, summary) -> None:
    t = summary["totals"]
    print(f"{sc.name}: n = {sc.rod.n:g}, N = {sc.rod.segments}, path {list(sc.load.path)}")
    print(f"  {t['equilibria']} equilibria, {t['relaxations']} relaxations, {t['iterations']} iterations, solver {summary['wall_s']:.2f} s")
    if not jumps:
        print("  no jumps")
    else:
        rich = any("richardson_alpha" in j for j in jumps)
        head = f"  {'dir':>4}  {'alpha (DER)':>14}  {'alpha (ref)':>14}  {'rel. error':>10}  {'landing dκ0':>11}  {'piece':>5}"
        print(head + (f"  {'Richardson':>14}  {'rel. error':>10}" if rich else ""))
        fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
        for j in jumps:
            line = (
                f"  {j['direction']:>4}  {j['alpha']:14.8g}  {fmt(j.get('reference_alpha'), '14.8g'):>14}  "
                f"{fmt(j.get('relative_error'), '10.2e'):>10}  {fmt(j.get('landing_clamp_curvature_error'), '11.2e'):>11}  "
                f"{fmt(j.get('landing_piece'), 'd'):>5}"
            )
            if rich:
                line += f"  {j['richardson_alpha']:14.8g}  {fmt(j.get('richardson_relative_error'), '10.2e'):>10}"
            print(line)
    print(f"  wrote {out}/")
