"""``drod ramp SCENARIO [--out DIR] [--resume]``: run a load-ramp scenario.

Writes equilibria.csv (as it goes), jumps.json, summary.json, ramp.png and ramp.rrd into DIR
(default ``out/<scenario name>``); prints the jumps next to the reference folds. DIR is claimed
before any work (drod.cli.outdir: locked for the duration of the run, a second run into it refuses;
a DIR holding another run's results, e.g. of another scenario with the same ``name``, is refused
unless --force); a fresh run then removes every file drod wrote there before
(drod.ramp.output.OWNED_FILES), and nothing else.

Exit status 0 only when the ramp completed and, with ``[reference] compare``, its jumps are the
ones the reference branch predicts (drod.ramp.check.reference_check). Jumps that disagree (a fold
stepped over, a spurious jump) exit 1 with the results written and summary.json saying why
(``success`` false, ``failure``); so does a reference branch that failed (``branch.success``
false: it is reported, and the ramp is not run against it).

Out of plane (issue 22): when the reference is compared, summary.json's ``out_of_plane`` says for
each leg the first load at which the followed state was unstable out of its plane (the reference's
out-of-plane operator at the same state, docs/out-of-plane.md; Poisson's ratio the scenario's
``[rod] poisson`` if it has one, else 0.35), and every jump in jumps.json gains
``out_of_plane_unstable_before`` (was the state it left already unstable out of plane?) and
``leg_first_out_of_plane_unstable_alpha``. A planar snap after that load is one a free filament
does not make: it has left the plane before.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

from drod.status import code_versions  # the provenance a checkpoint records (tests patch it here)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (TOML), e.g. scenarios/quick.toml")
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default: out/<scenario name>)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in DIR from its last accepted equilibrium")
    p.add_argument("--no-rerun", action="store_true", help="do not write ramp.rrd (overrides [output] rerun)")
    p.add_argument("--no-figures", action="store_true", help="do not write ramp.png (overrides [output] figures)")
    p.add_argument("--richardson", action="store_true",
                   help="also ramp at twice the segments and extrapolate each fold to N -> infinity (overrides [detect] richardson)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    from drod.cli.outdir import add_force_flag

    add_force_flag(p)


def _versions() -> dict:
    import numpy

    # Warp's version from its distribution metadata (code_versions): only the kernel and launch
    # modules import warp
    v = {**code_versions(), "python": platform.python_version(), "numpy": numpy.__version__}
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

    from drod.cli.outdir import claim

    # a given --out first: its refusals (a file, read-only, busy) need no numerical import; which
    # run's results it may hold is known only from the scenario (recorded below)
    held = claim(Path(args.out), command="ramp", arguments=None, resume=args.resume) if args.out else None

    from drod.ramp.output import OWNED_FILES, OWNED_PATTERNS, RunDirectory, safe_out_dir, scenario_fingerprint
    from drod.ramp.scenario import load_scenario

    sc = load_scenario(args.scenario)
    if sc.rod.model == "3d":  # the 3D rod's ramp (drod.rod3d): its own engine, files and figure
        from drod.cli.ramp3d import run3d

        return run3d(args, sc, held=held)
    out = Path(args.out) if args.out else safe_out_dir("out", sc.name)
    if sc.reference.compare:  # the reference branch it is held against must be computable
        from drod.cli.limits import check_reference
        from drod.ramp.check import REFERENCE_MARGIN

        top = REFERENCE_MARGIN * max(sc.load.path)
        check_reference(sc.rod.n, top, what=f"{args.scenario}: the reference branch",
                        fix="lower rod.n or the path's largest alpha, or set [reference] compare = false")
    use_richardson = sc.detect.richardson or args.richardson
    params, relax_params = _numerics(sc, use_richardson)
    # every option that changes the numbers is part of the fingerprint: --resume never mixes them
    options = {"richardson": use_richardson, "ramp": dataclasses.asdict(params), "relax": dataclasses.asdict(relax_params)}
    fingerprint = scenario_fingerprint(sc.to_dict(), options=options)
    # before any work: a file, read-only, busy, or another run's results (e.g. of another scenario
    # with the same name) is refused here, in one line
    record = dict(command="ramp", arguments={"scenario": sc.name, "fingerprint": fingerprint},
                  owned=OWNED_FILES + OWNED_PATTERNS, force=args.force, resume=args.resume)
    if held is not None:
        held.record(**record)
    else:
        claim(out, **record)
    run_dir = RunDirectory(out, fingerprint=fingerprint, resume=args.resume, versions=code_versions())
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
        import json

        done = json.loads((out / "summary.json").read_text())
        if done.get("success") is False:  # complete, but not an answer: the exit says so again
            print(f"drod: {out}: this run is complete and failed: {done.get('failure')}", file=sys.stderr)
            return 1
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
        if not branch.success:  # never compare against (or plot) a branch that failed
            if progress is not None:
                progress.close()
            print(f"drod: the reference branch for n = {sc.rod.n:g} failed ({branch.status}: {branch.message}); "
                  f"the ramp was not run: set [reference] compare = false in {args.scenario} to ramp without it",
                  file=sys.stderr)
            return 1

    recorder = None
    if sc.output.rerun and not args.no_rerun:
        from drod.ramp.observers import RerunRecorder, run_recording_id

        name = "ramp.rrd" if not args.resume else f"ramp-resumed-{run_dir.resumed_state.n_records}.rrd"
        recorder = RerunRecorder(out / name, name=sc.name, recording_id=run_recording_id(out, resume=args.resume),
                                 n=sc.rod.n, load_path=sc.load.path, branch=branch)
        observers.insert(0, recorder)  # on disk before the run directory checkpoints a step

    try:
        if recorder is not None and args.resume:  # the scalars a killed part may not have sent
            recorder.backfill_csv_rows(run_dir.read_records())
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
    failure = None
    if branch is not None:
        check = reference_check(sc.load.path, branch, jumps)
        if not check.consistent:  # not an answer: the results stay for diagnosis, the exit says so
            failure = f"the jumps disagree with the reference: {check.message()}"
    records = run_dir.read_records()
    oop = None
    if branch is not None:
        oop = _out_of_plane(sc, branch, records, jumps)
        run_dir.write_jumps(jumps)
    totals = run_dir.run_totals(result)
    summary = {
        "scenario": sc.to_dict(),
        "versions": _versions(),
        "status": result.status,
        "message": result.message,
        # the run's verdict: false when the jumps disagree with the reference (failure says how)
        "success": failure is None,
        "failure": failure,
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
    if oop is not None:
        summary["out_of_plane"] = oop
    if rich is not None:
        summary["richardson"] = {k: v for k, v in rich.to_dict().items() if k != "jumps_fine"}
    if sc.output.figures and not args.no_figures:
        from drod.plots import plot_ramp

        plot_ramp(out / "ramp.png", records, jumps, branch=branch, title=sc.name, snaps=result.jumps)
    run_dir.write_summary(summary)
    if not args.quiet:
        _print_table(sc, out, jumps, summary)
    if failure is not None:
        print(f"drod: ramp failed: {failure} (results in {out}/, summary.json says so)", file=sys.stderr)
        return 1
    return 0


def _out_of_plane(sc, branch, records, jumps) -> dict:
    """summary.json's ``out_of_plane`` and the jumps' out-of-plane keys (in place): the reference's
    out-of-plane stability of the followed states, leg by leg (drod.reference.legs_out_of_plane)."""
    from drod.reference import legs_out_of_plane, out_of_plane_onsets
    from drod.reference.out_of_plane import DEFAULT_POISSON

    nu = getattr(sc.rod, "poisson", None)
    nu = DEFAULT_POISSON if nu is None else float(nu)
    res = out_of_plane_onsets(branch, poisson=nu)
    legs = legs_out_of_plane(branch, records, poisson=nu, onsets=res)
    for j in jumps:
        before = j["before"]
        a = float(before["alpha"])
        leg = next((lg for lg in legs if lg["direction"] == j["direction"]
                    and min(lg["alpha_start"], lg["alpha_end"]) <= a <= max(lg["alpha_start"], lg["alpha_end"])), None)
        j["leg_first_out_of_plane_unstable_alpha"] = None if leg is None else leg["first_unstable_alpha"]
        # the state the snap leaves, on its own (a piece may regain stability later in the leg)
        alone = legs_out_of_plane(branch, [before], poisson=nu, onsets=res)
        j["out_of_plane_unstable_before"] = bool(alone and alone[0]["unstable_records"] == 1)
    return {"poisson": nu, "status": res.status, "message": res.message,
            "onsets": [o.to_json() for o in res.onsets], "legs": legs}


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
    oop = summary.get("out_of_plane")
    if oop is not None:
        for lg in oop["legs"]:
            first = lg["first_unstable_alpha"]
            print(f"  leg {lg['leg']} ({lg['direction']}, alpha {lg['alpha_start']:g} -> {lg['alpha_end']:g}): "
                  + ("stable out of plane throughout" if first is None else
                     f"out-of-plane unstable from alpha = {first:g}"
                     + ("" if lg["onset_alpha"] is None else f" (onset {lg['onset_alpha']:.8g})")
                     + f", piece {lg['piece']} (nu = {oop['poisson']:g})"))
    print(f"  wrote {out}/")
