"""``drod relax``: one discrete-elastic-rod equilibrium on the branch connected to the rest shape.

Exit status 0 for a converged equilibrium on that branch; 1 when the relaxation did not converge
or diverged (the printed state is then NOT an equilibrium) or when the ramp from the rest shape
snapped (status "snapped": alpha lies past a fold of that branch, and the printed state is an
equilibrium of another branch); bad arguments raise ValueError (exit 2 via drod.cli).

Up front (before any work): more than drod.ramp.scenario.MAX_SEGMENTS edges, or more than
MAX_INCREMENTS load increments of the ramp from rest, are refused (drod.cli.limits). With
``--out DIR`` the result is also written to DIR/relax.json (the ``--json`` object, status
included) and, for an equilibrium only, its edge angles to DIR/phi.csv; DIR is claimed first
(drod.cli.outdir).
"""

from __future__ import annotations

import json
import math

_SCALARS = (
    "n",
    "alpha",
    "segments",
    "method",
    "status",
    "converged",
    "iterations",
    "residual",
    "clamp_curvature",
    "tip_x",
    "tip_y",
    "tip_angle",
    "energy",
    "hamiltonian_spread",
    "stable",
    "wall_s",
    "message",
)


def add_arguments(parser) -> None:
    parser.add_argument("--n", type=float, required=True, help="number of windings of the rest circle (> 0)")
    parser.add_argument("--alpha", type=float, required=True, help="load alpha = rho g L^3 / K")
    parser.add_argument("--segments", type=int, required=True, help="number of edges N (>= 2)")
    parser.add_argument(
        "--method", default="preconditioned",
        help="relaxation scheme: preconditioned (default), viscous, kinetic, or newton (may end on an unstable state)",
    )
    parser.add_argument("--tol", type=float, default=None, help="residual tolerance [rad] (default 1e-10)")
    parser.add_argument("--max-iterations", type=int, default=None, help="cap on pseudo-time steps per relaxation (the one at alpha, or each increment of the fallback ramp)")
    parser.add_argument("--alpha-step", type=float, default=None, help="largest load increment of the fallback ramp from rest, run when the branch cannot be followed to alpha in one launch (default 50, halved automatically where the branch turns)")
    parser.add_argument("--allow-coarse", action="store_true",
                        help="relax a rod too coarse for its n or alpha anyway (default: refuse, naming the segments needed)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="also write relax.json (the --json object) and phi.csv (edge angles) into DIR")
    from drod.cli.outdir import add_force_flag

    add_force_flag(parser)


def _json_value(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None  # JSON has no NaN; diverged observables become null
    return v


# Most load increments of the ramp from rest that the command accepts (alpha / alpha_step): each
# is one relaxation (>= ~1 ms); 100000 is minutes of work, and 1000 times what alpha = 5000 needs at
# the default increment. --alpha 1e9 at the default increment (2e7 relaxations) is refused at once.
MAX_INCREMENTS = 100_000


def run(args) -> int:
    # the directory first: its refusals need no numerical import (getattr: tools/bench_from_rest.py
    # calls run() with a namespace of the older flags)
    out_dir = getattr(args, "out", None)
    if out_dir is not None:
        from pathlib import Path

        from drod.cli.outdir import claim, run_arguments

        claim(Path(out_dir), command="relax", arguments=run_arguments(args, exclude=("json",)),
              owned=("relax.json", "phi.csv"), force=getattr(args, "force", False))

    from drod.cli import limits
    from drod.der import RelaxParams
    from drod.der import model as dm
    from drod.quantities import check_alpha, check_n, check_segments
    from drod.ramp import relax_from_rest
    from drod.ramp.engine import DEFAULT_ALPHA_STEP

    # the scenario's cap holds here too (a --segments of 1e7 took 17.7 s and 2.5 GB): first, since
    # check_resolution accepts any N large enough
    limits.check_segments(check_segments(args.segments))
    if not args.allow_coarse:  # a rod too coarse is the more basic refusal: say that first
        try:
            dm.check_resolution(check_n(args.n), check_segments(args.segments), check_alpha(args.alpha))
        except OverflowError:  # the segments needed overflow a float: no resolution is enough
            raise ValueError(f"--n {args.n:g} with --alpha {args.alpha:g} is beyond any resolution") from None
    step = DEFAULT_ALPHA_STEP if args.alpha_step is None else args.alpha_step
    if math.isfinite(args.alpha) and step > 0 and math.isfinite(step):
        increments = math.ceil(abs(args.alpha) / step)
        if increments > MAX_INCREMENTS:
            raise ValueError(
                f"--alpha {args.alpha:g} in increments of {step:g} is {increments} relaxations, more than "
                f"{MAX_INCREMENTS}; raise --alpha-step"
            )

    kw = {"method": args.method}
    if args.tol is not None:
        kw["tol"] = args.tol
    if args.max_iterations is not None:
        kw["max_iterations"] = args.max_iterations
    params = RelaxParams(**kw)
    result = relax_from_rest(args.n, args.alpha, args.segments, params=params, alpha_step=args.alpha_step,
                             allow_coarse=args.allow_coarse)
    if out_dir is not None:
        import csv
        from pathlib import Path

        out = Path(out_dir)
        (out / "relax.json").write_text(json.dumps({k: _json_value(getattr(result, k)) for k in _SCALARS}, indent=2) + "\n")
        if result.converged:  # the shape of a state that is not an equilibrium is not written out
            with open(out / "phi.csv", "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["edge", "phi"])
                for i, v in enumerate(result.phi):
                    w.writerow([i, repr(float(v))])
    if args.json:
        print(json.dumps({k: _json_value(getattr(result, k)) for k in _SCALARS}))
    else:
        head = ("equilibrium" if result.converged else
                "equilibrium of ANOTHER branch (snapped past a fold)" if result.status == "snapped" else
                f"NOT AN EQUILIBRIUM ({result.status})")
        print(f"drod relax: n = {result.n:g}, alpha = {result.alpha:g}, N = {result.segments}, method = {result.method}: {head}")
        print(f"  {result.message}")
        for k in ("clamp_curvature", "tip_x", "tip_y", "tip_angle", "energy", "hamiltonian_spread", "residual"):
            print(f"  {k:<20s} {getattr(result, k): .12g}")
        print(f"  {'stable':<20s} {result.stable}")
        print(f"  {'iterations':<20s} {result.iterations}")
        print(f"  {'wall_s':<20s} {result.wall_s:.4g}")
    return 0 if result.converged else 1
