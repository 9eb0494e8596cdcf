"""PyElastica against drod's 3D rod: one post-buckled (out-of-plane) state of the n = 2 filament at
two loads, nu = 0.35.

PyElastica's scene is tools/peers/pyelastica_scene.py's, at its best settings (midpoint clamp,
EA/EI = 1e6, inflated rotational inertia; every value and its reason there), with its Poisson ratio
set to nu so that its torsional stiffness G J = EI / (1 + nu) is drod's. A dynamic relaxation from
the symmetric planar state would sit on the saddle for a long time before the out-of-plane mode
grows, so PyElastica starts from drod's 3D equilibrium at N = 100 (interpolated to its nodes and
elements), with the full load from t = 0, damped at ``--damping-factor`` times the critical damping
of the 3D state's slowest mode (2 sqrt(lambda_min), lambda_min from drod's Hessian), and runs until
its tip speed is below 1e-6 after at least ``--min-time`` time units: it relaxes to its own
equilibrium near the start. The kinetic energy is traced every 0.25 time units (JSON) and its
decay shown beside the status: a static end state is one whose kinetic energy has decayed by
orders of magnitude, not one the run merely stopped in. Damping: at factor 1 (critical for the
slowest mode) the kinetic energy of the alpha = 80 and 100 states grows again after t ~ 1.5 while
the tip is nearly still, and the run diverges or keeps oscillating whatever the time step (N = 40
at 0.29-0.9 of the stability limit, N = 80 to t = 40); at factor 4 it decays by ten orders of
magnitude by t ~ 3 (results/rod3d/pyelastica.md): factor 4 is PyElastica's best setting here.
The tips (PyElastica's finest N against drod's N = 200) are compared with the sum of both codes'
errors: drod's at N = 200 from N = 100 and 200 (second order: |tip_100 - tip_200| / 3),
PyElastica's from its two resolutions (the same rule) plus its extensibility error (~1.5e-4 at
EA/EI = 1e6, pyelastica_scene.py).

    python tools/peers/pyelastica_3d.py --alphas 60 100 --N 40 80 --damping-factor 4   # results/rod3d/pyelastica.md
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling scene module (a tool, not a package)
import pyelastica_scene as S  # noqa: E402

from drod.rod3d import model as M  # noqa: E402
from drod.rod3d.ramp import Ramp3DParams, run_ramp3d  # noqa: E402

NU = 0.35
# sampling interval of the kinetic-energy trace [time units]: ~1/20 of the slowest mode's period
TRACE_EVERY = 0.25


def drod_state(alpha: float, N: int):
    """drod's stable 3D state at alpha on the ramp from the rest shape (the +z image)."""
    r = run_ramp3d(2, N, Ramp3DParams(path=(0.0, alpha), step=2.0, poisson=NU))
    if not r.success:
        raise SystemExit(f"drod 3D ramp failed: {r.message}")
    return r.records[-1]


def run_pe(alpha: float, N: int, start, *, min_time: float, max_time: float, dt_factor: float | None = None,
           damping_factor: float = 4.0) -> dict:
    settings = dataclasses.replace(S.PyElasticaSettings(), poisson_ratio=NU, ramp_time=0.0,
                                   damping=damping_factor * 2.0 * np.sqrt(max(start.min_eigenvalue, 1e-2)),
                                   max_time=max_time)
    S.warm_up()
    limit = S.stability_limit_dt(2, alpha, N, settings=settings)["dt_limit"]
    dt = (settings.dt_safety if dt_factor is None else dt_factor) * limit
    # the limit is measured from the planar rest shape; from the 3D start a run may still
    # diverge: retry with dt * dt_retry_factor, as pyelastica_scene.run_pyelastica does
    for attempt in range(settings.dt_retries + 1):
        out = _relax_from(alpha, N, start, settings, dt, min_time)
        if out["status"] != "diverged":
            break
        dt *= settings.dt_retry_factor
    out["dt_retries"] = attempt
    out["dt_limit"] = limit
    return out


def _kinetic_energy(rod) -> float:
    """Translational plus rotational kinetic energy of the PyElastica rod [K/L units]."""
    v = rod.velocity_collection
    w = rod.omega_collection  # body-frame angular velocities (3, N)
    J = rod.mass_second_moment_of_inertia  # (3, 3, N), body frame
    rot = np.einsum("in,ijn,jn->", w, J, w)
    return float(0.5 * np.sum(rod.mass * np.sum(v * v, axis=0)) + 0.5 * rot)


def _relax_from(alpha, N, start, settings, dt, min_time) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    sim, rod, stepper, mat = S.build_scene(2, alpha, N, dt=dt, settings=settings, ramp_time=0.0)
    h, _, _, s_node = S.rest_geometry(2, N, settings)
    # drod's centreline at PyElastica's node arclengths (node 0 at s = -h/2 on the clamp's stub)
    xd = start.nodes
    sd = np.linspace(0.0, 1.0, xd.shape[0])
    pos = np.vstack([np.interp(np.clip(s_node, 0.0, 1.0), sd, xd[:, k]) for k in range(3)])
    pos[:, 0] = [-h / 2, 0.0, 0.0]
    pos[:, 1] = [h / 2, 0.0, 0.0]
    # directors (rows d1, d2, d3): PyElastica's d1 is the rest plane's normal = drod's d2,
    # d3 the element's chord, d2 = d3 x d1
    F = M.frames(start.quats)
    s_elem = 0.5 * (s_node[:-1] + s_node[1:])
    k_edge = np.clip((s_elem * (xd.shape[0] - 1)).astype(int), 0, xd.shape[0] - 2)
    D = np.zeros((3, 3, N))
    for j in range(N):
        t = pos[:, j + 1] - pos[:, j]
        t /= np.linalg.norm(t)
        d1 = F[k_edge[j]][:, 1] if j > 0 else np.array([0.0, 0.0, 1.0])
        d1 = d1 - (d1 @ t) * t
        d1 /= np.linalg.norm(d1)
        D[0, :, j], D[2, :, j], D[1, :, j] = d1, t, np.cross(t, d1)
    rod.position_collection[:] = pos
    rod.director_collection[:] = D
    t = np.float64(0.0)
    k, v = 0, np.nan
    status = "max_time"
    trace = []  # (time, tip speed, kinetic energy): the decay that certifies a static end state
    next_trace = 0.0
    with np.errstate(all="ignore"):
        while t < settings.max_time:
            t = stepper.step(sim, t, np.float64(dt))
            k += 1
            if k % settings.check_every == 0:
                v = float(np.linalg.norm(rod.velocity_collection[:, -1]))
                if t >= next_trace:
                    trace.append((float(t), v, _kinetic_energy(rod)))
                    next_trace += TRACE_EVERY
                if not np.isfinite(v) or v > settings.blowup_speed:
                    status = "diverged"
                    break
                if t >= min_time and v < settings.tip_speed_tol:
                    status = "static"
                    break
    return dict(N=N, alpha=alpha, status=status, tip=rod.position_collection[:, -1].tolist(), steps=k,
                sim_time=float(t), dt=dt, trace=trace, final_kinetic_energy=_kinetic_energy(rod), cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - t0,
                final_tip_speed=v, damping=settings.damping,
                max_axial_strain=float(np.abs(rod.lengths / rod.rest_lengths - 1).max()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--alphas", type=float, nargs="+", default=[60.0, 100.0])
    ap.add_argument("--N", type=int, nargs="+", default=[40, 80])
    ap.add_argument("--min-time", type=float, default=3.0)
    ap.add_argument("--max-time", type=float, default=40.0)
    ap.add_argument("--dt-factor", type=float, default=None,
                    help="time step as a fraction of the measured stability limit (default: the scene's 0.9)")
    ap.add_argument("--damping-factor", type=float, default=4.0,
                    help="damping as a multiple of 2 sqrt(lambda_min), critical for the slowest mode (4: see above)")
    ap.add_argument("--name", default="pyelastica", help="basename of the .md / .json written into --out")
    ap.add_argument("--out", default="results/rod3d")
    args = ap.parse_args()
    rows = []
    cmd = "python tools/peers/pyelastica_3d.py " + " ".join(sys.argv[1:])
    lines = ["# PyElastica against drod's 3D rod (n = 2, nu = 0.35, post-buckled states)", "",
             f"`{cmd.strip()}`", "",
             "| alpha | code | N | tip x | tip y | tip z | status | sim. time | kinetic energy: max after t = 1 -> end "
             "| CPU [s] |", "|---|---|---|---|---|---|---|---|---|---|"]
    for alpha in args.alphas:
        d100, d200 = drod_state(alpha, 100), drod_state(alpha, 200)
        tips = {100: np.array([d100.tip_x, d100.tip_y, d100.tip_z]), 200: np.array([d200.tip_x, d200.tip_y, d200.tip_z])}
        # drod's error at N = 200 (second order: (tip_100 - tip_200) / 3, Richardson)
        drod_err = float(np.linalg.norm(tips[100] - tips[200]) / 3.0)
        for N in (100, 200):
            lines.append(f"| {alpha:g} | drod 3D | {N} | {tips[N][0]:.6f} | {tips[N][1]:.6f} | {tips[N][2]:.6f} | "
                         f"converged (lambda_min {(d100 if N == 100 else d200).min_eigenvalue:.3f}) | | | |")
        pe = [run_pe(alpha, N, d100, min_time=args.min_time, max_time=args.max_time, dt_factor=args.dt_factor,
                     damping_factor=args.damping_factor) for N in args.N]
        for p in pe:
            late = [ke for t, _, ke in p["trace"] if t >= 1.0]
            ke = f"{max(late):.1e} -> {p['final_kinetic_energy']:.1e}" if late else ""
            lines.append(f"| {alpha:g} | PyElastica | {p['N']} | {p['tip'][0]:.6f} | {p['tip'][1]:.6f} | "
                         f"{p['tip'][2]:.6f} | {p['status']} | {p['sim_time']:.1f} | {ke} | {p['cpu_s']:.1f} |")
        static = [p for p in pe if p["status"] == "static"]
        # PyElastica's error at its finest N: its mesh part (second order with the midpoint clamp:
        # successive difference / 3) plus its extensibility part ~1.5e-4 at EA/EI = 1e6
        # (pyelastica_scene.py); with one N only the latter is known
        pe_err = (float(np.linalg.norm(np.array(pe[-1]["tip"]) - np.array(pe[-2]["tip"]))) / 3.0 + 1.5e-4
                  if len(pe) > 1 else 1.5e-4)
        diff = float(np.linalg.norm(np.array(pe[-1]["tip"]) - tips[200]))
        ok = len(static) == len(pe)
        rows.append(dict(alpha=alpha, drod_tips={k: v.tolist() for k, v in tips.items()},
                         drod_min_eigenvalue={100: d100.min_eigenvalue, 200: d200.min_eigenvalue}, pyelastica=pe,
                         drod_error=drod_err, pyelastica_error=pe_err, tip_difference=diff, all_static=ok))
        if ok:
            lines.append(f"| {alpha:g} | difference (PyElastica N = {pe[-1]['N']} vs drod N = 200) | | "
                         f"{diff:.2e} | | | within {drod_err + pe_err:.2e} (drod {drod_err:.1e} + PyElastica "
                         f"{pe_err:.1e})? {'yes' if diff <= drod_err + pe_err else 'NO'} | | | |")
        else:
            lines.append(f"| {alpha:g} | no comparison: PyElastica not static at every N | | | | | | | | |")
    lines += ["", "drod's error: |tip(100) - tip(200)| / 3 (second order). PyElastica's: |tip(N1) - tip(N2)| / 3 "
              "plus 1.5e-4 for its extensibility at EA/EI = 1e6 (tools/peers/pyelastica_scene.py). Static: tip "
              "speed < 1e-6 after t = 3; the kinetic-energy column is its largest value after t = 1 and its end "
              "value (the JSON has the trace every 0.25 time units). Why the damping is 4x critical: "
              "pyelastica-damping.md."]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    (out / f"{args.name}.json").write_text(json.dumps(rows, indent=2, default=float) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
