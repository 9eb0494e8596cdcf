"""``drod ramp SCENARIO`` for a scenario with ``[rod] model = "3d"``: the 3D rod's ramp
(drod.rod3d.ramp), its run directory, recording and figure. Called by drod/cli/ramp.py."""

from __future__ import annotations

import platform
from pathlib import Path


def _versions() -> dict:
    import numpy

    from drod.status import code_versions

    # Warp's version from its distribution metadata (code_versions): only the kernel and launch
    # modules import warp
    return {**code_versions(), "python": platform.python_version(), "numpy": numpy.__version__}


def run3d(args, sc, *, held=None) -> int:
    from drod.ramp.output import safe_out_dir
    from drod.rod3d.contact import DEFAULT_DIAMETER
    from drod.rod3d.output import RunDirectory3D
    from drod.rod3d.ramp import Ramp3DParams, run_ramp3d
    from drod.rod3d.relax import Relax3DParams

    if sc.detect.richardson or args.richardson:
        raise ValueError(f"{sc.source}: --richardson / [detect] richardson is not supported for [rod] model = \"3d\"")
    if sc.relax.method not in ("preconditioned", "newton"):
        raise ValueError(f"{sc.source}: 'relax.method' = {sc.relax.method!r}: the 3D rod relaxes by its modified "
                         "Newton method only (leave the key out, or use \"preconditioned\")")
    out = Path(args.out) if args.out else safe_out_dir("out", sc.name)
    # the one output-directory guard, before any work: a file, read-only, busy, or another run's
    # results (e.g. of another scenario with the same name) refused in one line
    from drod.cli.outdir import claim
    from drod.ramp.output import OWNED_FILES, OWNED_PATTERNS, scenario_fingerprint

    fingerprint = scenario_fingerprint(sc.to_dict())
    record = dict(command="ramp", arguments={"scenario": sc.name, "fingerprint": fingerprint},
                  owned=OWNED_FILES + OWNED_PATTERNS, force=args.force, resume=args.resume)
    if held is not None:
        held.record(**record)
    else:
        claim(out, **record)
    params = Ramp3DParams(path=sc.load.path, step=sc.load.step, poisson=sc.rod.poisson, fold_tol=sc.detect.fold_tol,
                          continuity_tol=sc.detect.continuity_tol,
                          diameter=sc.rod.diameter if sc.rod.diameter is not None else DEFAULT_DIAMETER)
    rkw = {k: getattr(sc.relax, k) for k in ("tol", "max_iterations") if getattr(sc.relax, k) is not None}
    relax_params = Relax3DParams(**rkw)
    from drod.rod3d.model import Rod3DModel
    from drod.status import code_versions

    if args.resume and (out / "summary.json").is_file() and (out / "checkpoint.npz").is_file():
        print(f"{out}: this run is already complete (summary.json exists); nothing to resume")
        return 0
    run_dir = RunDirectory3D(out, fingerprint=fingerprint, resume=args.resume, versions=code_versions())
    observers = [run_dir]
    recorder = None
    try:
        resume = run_dir.resume_state(Rod3DModel(sc.rod.n, sc.rod.segments, params.poisson))
        if sc.output.rerun and not args.no_rerun:
            from drod.rod3d.recording import Rerun3DRecorder

            # a resumed run records its part beside the first one's (as a planar ramp does)
            name = "ramp.rrd" if resume is None else f"ramp-resumed-{resume.n_records}.rrd"
            recorder = Rerun3DRecorder(out / name, name=sc.name)
            observers.insert(0, recorder)
        result = run_ramp3d(sc.rod.n, sc.rod.segments, params, relax_params=relax_params, observers=observers,
                            allow_coarse=sc.rod.allow_coarse, resume=resume)
    finally:
        if recorder is not None:
            recorder.close()
        run_dir.close()
    events = run_dir.events  # every event of the run, a resumed run's earlier ones included
    run_dir.write_jumps(events)
    n_before = 0 if resume is None else resume.n_records
    if not result.success:
        import sys

        print(f"drod: ramp failed: {result.message}", file=sys.stderr)
        return 1
    summary = {
        "scenario": sc.to_dict(), "versions": _versions(), "model": "3d", "status": result.status,
        "message": result.message, "wall_s": result.wall_s, "cpu_s": result.cpu_s, "resumed": resume is not None,
        "totals": {"equilibria": n_before + len(result.records), "events": len(events),
                   "relaxations": result.relaxations, "iterations": result.iterations,
                   "passes_through": sum(r["passes_through"] == "true" for r in run_dir.read_rows())},
        "numerics": {"fold_tol": params.fold_tol, "poisson": params.poisson, "diameter": params.diameter},
        "self_contact": "not modelled: min_distance_d in equilibria.csv is the smallest distance between "
                        "non-neighbouring parts of the centreline in diameters; passes_through flags < 1",
    }
    run_dir.write_summary(summary)
    if sc.output.figures and not args.no_figures:
        from drod.plots import plot_ramp3d

        # a resumed run has the shapes of its own part only; the curves come from every row
        records = run_dir.read_rows()[:n_before] + list(result.records)
        plot_ramp3d(out / "ramp.png", records, events, title=f"{sc.name} (3D rod, ν = {params.poisson:g})")
    if not args.quiet:
        print(f"{sc.name}: 3D rod, n = {sc.rod.n:g}, N = {sc.rod.segments}, nu = {params.poisson:g}, "
              f"path {list(sc.load.path)}")
        print(f"  {n_before + len(result.records)} equilibria, {result.relaxations} relaxations, solver {result.wall_s:.2f} s wall, "
              f"{result.cpu_s:.2f} s CPU")
        for e in events:
            print(f"  {e['kind']:>24} {e['direction']:>4} at alpha in [{e['bracket'][0]:.8g}, {e['bracket'][1]:.8g}]"
                  f"  landing tip z {e['landing']['tip_z']:+.4g} ({e['mirror']})")
        if not events:
            print("  no events")
        print(f"  wrote {out}/")
    return 0
