"""Part 4 of the Pareto benchmark (tools/bench_pareto.py): the PyElastica peer at its best settings,
the DER runs it is compared with, and the report step that regenerates the peer section of
results/pareto/summary.md from results/pareto/pareto.json.

The scene is tools/peers/pyelastica_scene.py (optional extra `peers`); this module times it against
drod in the same invocation and writes nothing itself except through the report step.

Usage: python tools/peers/pyelastica_bench.py run [--out results/pareto] [--peer-N 25 50 ...]
           run part 4 alone, merged into <out>/pareto.json (chart and tables regenerated), then report
       python tools/peers/pyelastica_bench.py report [--out results/pareto]
           rewrite the generated peer section and target row of <out>/summary.md from pareto.json
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import sys
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # tools/: the benchmark's shared helpers
from bench_pareto import N_LIST, N_WINDINGS, REF_NODES, timed  # noqa: E402

from drod import ReferenceParams, RelaxParams, equilibrium, relax, relax_from_rest  # noqa: E402

# ------------------------------------------------------------------------------------------- 4
PEER_ALPHA = 100.0
PEER_N = [25, 50, 100, 200]
# DER runs the peer is compared with, timed in the same invocation (same machine load): the two fast
# methods at the loosest and the tightest tolerance of part 1 (tol 1e-4 already reaches the DER's
# discretisation error, see summary.md), N as in part 1.
PEER_DER_METHODS = ("preconditioned", "newton")
PEER_DER_TOLS = (1e-4, 1e-10)
# the DER calls take ~0.1-2 ms: a median of 15 costs ~2 s in all and steadies them on a shared machine
PEER_DER_REPEATS = 15
# A stiffer PyElastica series beside the issue's EA/EI = 1e6: 16x stiffer makes the extensibility part
# of the tip error (~1.5e-4 at 1e6, measured by the extensibility check, ~1/EA) ~1e-5, about the
# discretisation part at N = 100 (the N = 50 one is ~5e-5 and falls like h^2); dt shrinks 4x.
PEER_STIFF_EA_OVER_EI = 1.6e7
PEER_STIFF_N = [50, 100]


# The two DER calls the peer is compared with. "relax": one relaxation from the rest shape with the load
# applied at once (as in part 1; at alpha = 100 it lands on the rest-shape branch: same tip as the ramp).
# "relax_from_rest": the load ramped 0 -> alpha along the branch (drod's guaranteed rest-shape-branch
# call; like PyElastica's gravity ramp, so the like-for-like and the conservative comparison).
DER_CALLS = {"relax": relax, "relax_from_rest": relax_from_rest}


def der_tip_runs(alpha, Ns, log):
    """Tip error, CPU and wall time (median of PEER_DER_REPEATS) of DER equilibria from the rest shape, for
    each call of DER_CALLS, method of PEER_DER_METHODS, N of Ns and tol of PEER_DER_TOLS; plus the continuum
    solver at the Chebyshev sizes REF_NODES (3 repeats, for the chart)."""
    ref = equilibrium(N_WINDINGS, alpha)
    rows = []
    for call, fn in DER_CALLS.items():
        for method in PEER_DER_METHODS:
            for N in Ns:
                for tol in PEER_DER_TOLS:
                    p = RelaxParams(method=method, tol=tol)
                    fn(N_WINDINGS, alpha, N, params=p)  # warm (kernel load, workspace)
                    r, wall, cpu, walls = timed(lambda: fn(N_WINDINGS, alpha, N, params=p), PEER_DER_REPEATS)
                    rows.append({"call": call, "method": method, "alpha": alpha, "N": N, "tol": tol, "status": r.status,
                                 "converged": bool(r.converged), "iterations": r.iterations, "wall_s": wall, "cpu_s": cpu,
                                 "tip_error": float(math.hypot(r.tip_x - ref.tip_x, r.tip_y - ref.tip_y))})
                    log(f"  der {call:>15s} {method:>14s} N={N:4d} tol={tol:.0e}: {r.status} {r.iterations:4d} steps "
                        f"tip err {rows[-1]['tip_error']:.3e} CPU {1e3 * cpu:.3f} ms wall {1e3 * wall:.3f} ms")
    for M in REF_NODES:
        try:
            sol, wall, cpu, walls = timed(lambda: equilibrium(N_WINDINGS, alpha, params=ReferenceParams(n_nodes=M)), 3)
        except ValueError:  # too coarse: its fold lies below alpha
            continue
        rows.append({"call": "equilibrium", "method": "reference", "alpha": alpha, "N": M, "tol": None, "status": "ok",
                     "converged": True, "iterations": None, "wall_s": wall, "cpu_s": cpu,
                     "tip_error": float(math.hypot(sol.tip_x - ref.tip_x, sol.tip_y - ref.tip_y))})
    return rows


def equal_accuracy(err, der_rows, call, method="preconditioned", tol=min(PEER_DER_TOLS)):
    """DER cost of ``call`` at the tip error ``err``: (a) the ``method``/``tol`` curve (sorted by N; tip
    error ~ h^2 decreasing) interpolated linearly in log(time) vs log(error) between the two runs bracketing
    ``err`` (None outside the measured range: no extrapolation); (b) the cheapest converged run (CPU), any
    method / tol of that call, at least as accurate."""
    mine = [r for r in der_rows if r.get("call") == call and r["converged"]]
    curve = sorted((r for r in mine if r["method"] == method and r["tol"] == tol), key=lambda r: r["N"])
    interp = None
    for r0, r1 in zip(curve, curve[1:]):
        if r0["tip_error"] >= err >= r1["tip_error"]:
            w = math.log(r0["tip_error"] / err) / math.log(r0["tip_error"] / r1["tip_error"])
            interp = {"method": method, "tol": tol, "between_N": [r0["N"], r1["N"]],
                      **{k: math.exp((1 - w) * math.log(r0[k]) + w * math.log(r1[k])) for k in ("cpu_s", "wall_s")}}
            break
    ok = [r for r in mine if r["tip_error"] <= err]
    best = min(ok, key=lambda r: r["cpu_s"]) if ok else None
    return {"interpolated": interp,
            "cheapest_as_accurate": best and {k: best[k] for k in ("method", "N", "tol", "cpu_s", "wall_s", "tip_error")}}


def compare(r, der):
    """Equal-accuracy comparison of one PyElastica run with each DER call; ratios = PyElastica / DER."""
    out = {}
    for call in DER_CALLS:
        eq = equal_accuracy(r["tip_error"], der, call)
        i, c = eq["interpolated"], eq["cheapest_as_accurate"]
        out[call] = eq | {"ratio_cpu_interpolated": i and r["cpu_s"] / i["cpu_s"],
                          "ratio_wall_interpolated": i and r["wall_s"] / i["wall_s"],
                          "ratio_cpu_cheapest": c and r["cpu_s"] / c["cpu_s"],
                          "ratio_wall_cheapest": c and r["wall_s"] / c["wall_s"]}
    return out


def peers(Ns, alpha, log, repeats=3, issue5=True, extensibility=True, stiff_N=PEER_STIFF_N):
    """PyElastica at its best settings for each N, the issue-5 setup at N = 25 (``issue5``), DER runs
    timed alongside, and the ratios at equal tip accuracy. Returns the "peers" part of pareto.json."""
    if importlib.util.find_spec("elastica") is None:
        log("  pyelastica not installed (pip install -e '.[peers]'): peer skipped")
        return {"skipped": "pyelastica not installed"}
    sys.path.insert(0, str(Path(__file__).parent))  # tools/peers: the scene
    import dataclasses

    import pyelastica_scene as pe

    info = pe.machine_info()
    t0 = time.perf_counter()
    jit_s = pe.warm_up()
    ref = pe.reference_from_drod(int(N_WINDINGS), alpha)
    log(f"  pyelastica {info['pyelastica']}, numba JIT warm-up {jit_s:.1f} s (not charged), load {os.getloadavg()}")
    settings = pe.PyElasticaSettings()
    rows = pe.sweep(int(N_WINDINGS), alpha, Ns, repeats=repeats, settings=settings, reference=ref, log=log)
    old = None
    if issue5:
        log("  issue-5 setup (first-node clamp, physical rotational inertia, r = 0.015 sqrt(h)), N = 25, one run:")
        old = pe.sweep(int(N_WINDINGS), alpha, [25], repeats=1, settings=pe.ISSUE5_SETTINGS, reference=ref, log=log)[0]
    ext = None
    if extensibility and settings.ea_over_ei is not None:
        # error ~ 1/EA: the EA-part of the tip error is 4/3 of the change EA -> 4 EA
        N_ext = 50
        base = next((r for r in rows if r["N"] == N_ext), None)
        stiff = dataclasses.replace(settings, ea_over_ei=4 * settings.ea_over_ei)
        log(f"  extensibility check: N = {N_ext}, EA/EI = {stiff.ea_over_ei:g}, one run:")
        four = pe.sweep(int(N_WINDINGS), alpha, [N_ext], repeats=1, settings=stiff, reference=ref, log=log)[0]
        if base is None:
            base = pe.sweep(int(N_WINDINGS), alpha, [N_ext], repeats=1, settings=settings, reference=ref, log=log)[0]
        d = float(math.hypot(base["tip_x"] - four["tip_x"], base["tip_y"] - four["tip_y"]))
        ext = {"N": N_ext, "ea_over_ei": settings.ea_over_ei, "tip_change_ea_x4": d, "extensibility_error_estimate": 4.0 / 3.0 * d,
               "tip_error": base["tip_error"], "tip_error_ea_x4": four["tip_error"], "cpu_ea_x4_s": four["cpu_s"]}
        log(f"  -> tip moves by {d:.2e}: extensibility part of the tip error at EA/EI = {settings.ea_over_ei:g} ~ {4 * d / 3:.2e}")
    stiff = []
    if stiff_N:
        st = dataclasses.replace(settings, ea_over_ei=PEER_STIFF_EA_OVER_EI)
        log(f"  stiffer series EA/EI = {PEER_STIFF_EA_OVER_EI:g}, one run per N:")
        stiff = pe.sweep(int(N_WINDINGS), alpha, stiff_N, repeats=1, settings=st, reference=ref, log=log)
    log("  DER runs timed alongside:")
    der = der_tip_runs(alpha, N_LIST, log)
    for r in rows + ([old] if old else []) + stiff:
        r["equal_accuracy"] = compare(r, der)
        for call, e in r["equal_accuracy"].items():
            i, c = e["interpolated"], e["cheapest_as_accurate"]
            si = "-" if not i else f"{1e3 * i['cpu_s']:.3f} ms CPU -> {e['ratio_cpu_interpolated']:.0f}x"
            sc = "-" if not c else f"{c['method']} N={c['N']} tol={c['tol']:g} {1e3 * c['cpu_s']:.3f} ms -> {e['ratio_cpu_cheapest']:.0f}x"
            log(f"  pyelastica N={r['N']} ({r['settings']['clamp']}, EA/EI {r['settings']['ea_over_ei']}): tip err "
                f"{r['tip_error']:.2e}, CPU {r['cpu_s']:.2f} s; {call}: interpolated {si}; cheapest as accurate {sc}")
    info["loadavg_end"] = os.getloadavg()
    info["peer_wall_s"] = time.perf_counter() - t0
    return {"alpha": alpha, "n": N_WINDINGS, "machine": info, "jit_warmup_s": jit_s,
            "reference": {k: v for k, v in ref.items() if not callable(v)},
            "settings": dataclasses.asdict(settings), "settings_issue5": dataclasses.asdict(pe.ISSUE5_SETTINGS),
            "repeats": repeats, "rows": rows, "issue5": old, "stiff": stiff, "extensibility_check": ext, "der": der}


def peer_series(peer):
    """(tag, run) for every PyElastica run: the best-settings sweep, the issue-5 setup, the stiffer series."""
    return ([("best", r) for r in peer.get("rows") or []] + ([("issue 5", peer["issue5"])] if peer.get("issue5") else [])
            + [(f"best, EA/EI {r['settings']['ea_over_ei']:g}", r) for r in peer.get("stiff") or []])


def peer_headline(peer):
    keys = ("N", "status", "tip_error", "shape_error", "cpu_s", "wall_s", "steps", "dt", "repeats", "equal_accuracy")
    if not peer.get("rows"):
        return {"skipped": peer.get("skipped")}
    return {"pyelastica": [{"setup": tag} | {k: r.get(k) for k in keys} for tag, r in peer_series(peer)]}



SUMMARY_BEGIN = "<!-- peer: generated by tools/bench_pareto.py (part 4); edits inside are overwritten -->"
SUMMARY_END = "<!-- /peer -->"
TARGET_ROW = "| >= 10x faster than PyElastica"


def _ratios(peer, call, kind="interpolated"):
    """CPU ratios PyElastica / DER(call) over the best-settings sweep (None where not measurable)."""
    return [r["equal_accuracy"][call][f"ratio_cpu_{kind}"] for r in sorted(peer["rows"], key=lambda r: r["N"])]


def peer_summary(peer):
    L = ["## PyElastica peer at its best settings (issue 13)", ""]
    if not peer.get("rows"):
        return L + [f"Not run: {peer.get('skipped', 'not run')}."]
    rows = sorted(peer["rows"], key=lambda r: r["N"])
    st = peer["settings"]
    L += ["Reproduce: `python tools/bench_pareto.py --peer-only` (re-runs only this part, " f"{peer['machine']['peer_wall_s']:.0f} s wall here, "
          "and merges it into `pareto.json`, `pareto.png`, `tables.md` and this section); the scene and every setting, with "
          "its reason, are in `tools/peers/pyelastica_scene.py` (`PyElasticaSettings`). Same scene as drod: n = 2, "
          f"alpha = {peer['alpha']:g}, clamped at s = 0, relaxed from the rest shape; tip error against `drod.equilibrium`.", "",
          "Settings: clamp at the midpoint of the first element (element 0 centred on s = 0 and held rigid, h = 1/(N - 1/2)), "
          f"EA/EI = {st['ea_over_ei']:g}, rotational inertia inflated to {st['rotational_inertia_scale']:g} rho A h^2 per length "
          "(the smallest value at which the measured PositionVerlet limit reaches the axial-wave limit), uniform damping "
          f"2 sqrt(alpha) = {rows[0]['material']['damping']:g}, gravity ramped 0 -> alpha over {st['ramp_time']:g}, static when "
          f"|v_tip| < {st['tip_speed_tol']:g}, dt = {st['dt_safety']:g} x the measured stability limit.", ""]
    L += peer_table(peer)
    L += ["", "Findings (all from this run):", ""]
    L.append(f"- PyElastica's tip error at N = {', '.join(str(r['N']) for r in rows)}: "
             + ", ".join(f"{r['tip_error']:.2e}" for r in rows) + "; CPU " + ", ".join(f"{r['cpu_s']:.1f}" for r in rows)
             + " s (wall " + ", ".join(f"{r['wall_s']:.1f}" for r in rows) + " s).")
    ext = peer.get("extensibility_check")
    if ext:
        L.append(f"- Extensibility floor: at N = {ext['N']}, EA/EI x 4 moves the tip by {ext['tip_change_ea_x4']:.2e}, so the "
                 f"EA/EI = {ext['ea_over_ei']:g} part of the tip error is ~{ext['extensibility_error_estimate']:.1e} (error ~ 1/EA). "
                 "With EA/EI fixed at the issue's value the PyElastica curve therefore flattens at about that level however fine "
                 "the mesh; going lower needs a stiffer EA, whose time step shrinks like 1/sqrt(EA) (stiffer series below).")
    for call, what in (("relax_from_rest", "drod.relax_from_rest (load ramped along the branch, like PyElastica's gravity ramp)"),
                       ("relax", "drod.relax (one relaxation from the rest shape, load at once; same branch and tip here)")):
        ri, rc = _ratios(peer, call), _ratios(peer, call, "cheapest")
        L.append(f"- Against {what}: PyElastica CPU time / drod CPU time at equal tip accuracy = "
                 + ", ".join(f"{_ratio(x)}x" for x in ri) + " (interpolated preconditioned tol 1e-10 curve) and "
                 + ", ".join(f"{_ratio(x)}x" for x in rc) + " (cheapest run at least as accurate) at N = "
                 + ", ".join(str(r["N"]) for r in rows) + ".")
    der = peer["der"]
    d0 = [r for r in der if r.get("call") == "relax" and r["method"] == "preconditioned" and r["tol"] == min(PEER_DER_TOLS)
          and r["N"] == rows[0]["N"]]
    every = [v for _, r in peer_series(peer) for e in r["equal_accuracy"].values() for k, v in e.items()
             if k.startswith("ratio_") and v is not None]
    if d0:
        L.append(f"- Where the peer wins: accuracy per element. At N = {rows[0]['N']} PyElastica's tip error is {rows[0]['tip_error']:.2e}, "
                 f"the DER's {d0[0]['tip_error']:.2e} ({d0[0]['tip_error'] / rows[0]['tip_error']:.2g}x larger): the Cosserat "
                 "discretisation with the cell-centred clamp has a much smaller error constant for the tip (it also carries "
                 "more unknowns per element: 3 positions per node, a director per element)."
                 + (" Per unit of CPU or wall time it wins nowhere on this chart (every ratio above is > 1)."
                    if every and min(every) > 1 else ""))
    span = {call: [r["cpu_s"] for r in der if r.get("call") == call and r["converged"]] for call in DER_CALLS}
    L.append("- The drod CPU times are " + " and ".join(f"{_ms(min(v))}-{_ms(max(v))} ms per {call}()" for call, v in span.items() if v)
             + f" over N = {min(N_LIST)}..{max(N_LIST)}: they grow far slower than N, so the ratios grow with the PyElastica time; the "
             "spread between the interpolated and the cheapest figure is timing jitter of millisecond calls on a shared machine.")
    for r in peer.get("stiff") or []:
        e = r["equal_accuracy"]["relax_from_rest"]
        L.append(f"- Stiffer series (EA/EI = {r['settings']['ea_over_ei']:g}, else the same), N = {r['N']}: tip error "
                 f"{r['tip_error']:.2e} in {r['cpu_s']:.1f} s CPU ({r['wall_s']:.1f} s wall), dt {r['dt']:.2e}; "
                 f"drod relax_from_rest at equal accuracy: {_ratio(e['ratio_cpu_interpolated'])}x (interpolated), "
                 f"{_ratio(e['ratio_cpu_cheapest'])}x (cheapest as accurate) in CPU.")
    if peer.get("issue5"):
        o = peer["issue5"]
        L.append(f"- Issue-5 setup for comparison (first-node clamp, physical rotational inertia, r = 0.015 sqrt(h)), N = {o['N']}: "
                 f"tip error {o['tip_error']:.2e} in {o['cpu_s']:.1f} s CPU ({o['wall_s']:.1f} s wall, dt {o['dt']:.2e}), against "
                 f"{rows[0]['tip_error']:.2e} in {rows[0]['cpu_s']:.1f} s with the best settings at the same N.")
    wc = [r["wall_s"] / r["cpu_s"] for r in rows]
    L.append(f"- Load: PyElastica's wall / CPU time was {min(wc):.2g} - {max(wc):.2g} in this run (the 2 cores were shared); "
             "the CPU ratios are the comparison, the wall ratios mostly measure the load.")
    L.append("- Times exclude numba's JIT warm-up and the dt bisection (a one-off tuning per N, listed above); "
             "including the bisection would raise the PyElastica side by that much.")
    return L


def peer_target_row(peer):
    rows = sorted(peer.get("rows") or [], key=lambda r: r["N"])
    if not rows:
        return None
    r = next((r for r in rows if r["N"] == 100), rows[-1])
    txt = (f"PyElastica at its best settings (midpoint clamp, EA/EI 1e6, inflated rotational inertia, gravity ramp), N = {r['N']}: "
           f"tip error {r['tip_error']:.2e} in {r['cpu_s']:.1f} s CPU ({r['wall_s']:.1f} s wall).")
    for call in ("relax_from_rest", "relax"):
        e = r["equal_accuracy"][call]
        i, c = e["interpolated"], e["cheapest_as_accurate"]
        if i:
            txt += f" drod {call}() at that tip error (interpolated): {_ms(i['cpu_s'])} ms CPU -> **{_ratio(e['ratio_cpu_interpolated'])}x**"
        if c:
            txt += (f" (cheapest as accurate: {c['method']} N = {c['N']}, {c['tip_error']:.1e}, {_ms(c['cpu_s'])} ms -> "
                    f"{_ratio(e['ratio_cpu_cheapest'])}x CPU, {_ratio(e['ratio_wall_cheapest'])}x wall).")
    allr = [x for call in DER_CALLS for x in _ratios(peer, call) + _ratios(peer, call, "cheapest") if x]
    if allr:
        txt += f" Over N = {rows[0]['N']}..{rows[-1]['N']}: {_ratio(min(allr))}x - {_ratio(max(allr))}x (section below)"
    met = "yes" if allr and min(allr) >= 10 else "no"
    return f"{TARGET_ROW} at the same tip accuracy | {txt} | {met} |"


def update_summary(path, data):
    """Regenerate the peer section (between SUMMARY_BEGIN/END) and the PyElastica target row of summary.md;
    the rest of the file is hand-written and left alone."""
    peer = data.get("peers", {})
    text = path.read_text() if path.exists() else "# Speed against accuracy: summary\n"
    block = "\n".join([SUMMARY_BEGIN, *peer_summary(peer), SUMMARY_END])
    if SUMMARY_BEGIN in text and SUMMARY_END in text:
        a, b = text.index(SUMMARY_BEGIN), text.index(SUMMARY_END) + len(SUMMARY_END)
        text = text[:a] + block + text[b:]
    elif "\n## Pareto chart" in text:
        a = text.index("\n## Pareto chart") + 1
        text = text[:a] + block + "\n\n" + text[a:]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    row = peer_target_row(peer)
    if row:
        text = "\n".join(row if ln.startswith(TARGET_ROW) else ln for ln in text.split("\n"))
    path.write_text(text)



def _ms(x):
    return "-" if x is None else f"{1e3 * x:.3f}"


def _ratio(x):
    return "-" if x is None else (f"{x:.3g}" if x < 100 else f"{x:,.0f}")


def peer_table(peer):
    if not peer.get("rows"):
        return [f"PyElastica skipped: {peer.get('skipped', 'not run')}"]
    series = peer_series(peer)
    L = ["| PyElastica setup | N | status | tip err | shape err | steps | dt | CPU [s] | wall [s] | runs |",
         "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for tag, r in series:
        L.append(f"| {tag} | {r['N']} | {r['status']} | {r['tip_error']:.2e} | {r['shape_error']:.2e} | {r['steps']} | {r['dt']:.2e} | "
                 f"{r['cpu_s']:.2f} | {r['wall_s']:.2f} | {r['repeats']} |")
    L += ["", "Equal tip accuracy (ratio = PyElastica time / drod time). Interpolated: the drod preconditioned tol 1e-10 "
          "curve in log time vs log error at PyElastica's error; cheapest: the cheapest drod run (preconditioned or newton, "
          "tol 1e-4 or 1e-10, N = 25..400) at least as accurate.", "",
          "| PyElastica setup | N | tip err | drod call | interpolated CPU [ms] | CPU ratio | wall ratio | cheapest as accurate | "
          "its CPU [ms] | CPU ratio | wall ratio |", "|---|---:|---:|---|---:|---:|---:|---|---:|---:|---:|"]
    for tag, r in series:
        for call, e in r["equal_accuracy"].items():
            i, c = e["interpolated"], e["cheapest_as_accurate"]
            cheap = "-" if not c else f"{c['method']} N={c['N']} tol={c['tol']:g} ({c['tip_error']:.1e})"
            L.append(f"| {tag} | {r['N']} | {r['tip_error']:.2e} | {call} | {_ms(i and i['cpu_s'])} | {_ratio(e['ratio_cpu_interpolated'])} | "
                     f"{_ratio(e['ratio_wall_interpolated'])} | {cheap} | {_ms(c and c['cpu_s'])} | {_ratio(e['ratio_cpu_cheapest'])} | "
                     f"{_ratio(e['ratio_wall_cheapest'])} |")
    m = peer["machine"]
    search = ", ".join(f"{t} N={r['N']}: {r['dt_search']['cpu_seconds']:.1f} s" for t, r in series)
    L += ["", f"Peer run machine: {m['platform']}, {m['cpu_count']} CPUs (shared), PyElastica {m['pyelastica']}, numpy {m['numpy']}; "
          f"1/5/15-min load average {tuple(round(x, 2) for x in m['loadavg_at_start'])} at start, "
          f"{tuple(round(x, 2) for x in m['loadavg_end'])} at end; whole peer part {m['peer_wall_s']:.0f} s wall. "
          "PyElastica times: build + relaxation, median of the runs (numba JIT and the dt bisection excluded; "
          f"dt bisection CPU {search}). drod: median of {PEER_DER_REPEATS} calls timed in the same invocation."]
    return L


def run(argv=None):
    """Part 4 alone, merged into <out>/pareto.json; chart, tables and the summary's peer section
    regenerated."""
    import bench_pareto

    ap = argparse.ArgumentParser(description="PyElastica peer alone (part 4 of tools/bench_pareto.py)")
    ap.add_argument("--out", default="results/pareto")
    ap.add_argument("--peer-N", type=int, nargs="*", default=PEER_N)
    ap.add_argument("--peer-repeats", type=int, default=3, help="PyElastica runs per N (median); ~9 s CPU each at N = 100")
    ap.add_argument("--no-issue5", action="store_true", help="skip the issue-5 PyElastica setup (N = 25, ~8 s CPU)")
    ap.add_argument("--peer-stiff-N", type=int, nargs="*", default=PEER_STIFF_N,
                    help=f"N of the EA/EI = {PEER_STIFF_EA_OVER_EI:g} series (one run each; ~40 s CPU at N = 100); none: skip")
    args = ap.parse_args(argv)
    out = Path(args.out)
    src = out / "pareto.json"
    if not src.exists():
        sys.exit(f"the peer run needs an existing {src} (run tools/bench_pareto.py once first)")
    data = json.loads(src.read_text())
    print(f"== peers only (merged into {src})", flush=True)
    relax(N_WINDINGS, 10.0, 20)  # load kernels outside the timings
    peer = peers(args.peer_N, PEER_ALPHA, lambda s: print(s, flush=True), repeats=args.peer_repeats,
                 issue5=not args.no_issue5, stiff_N=args.peer_stiff_N)
    if "skipped" in peer:
        print(f"  nothing merged: {src} and the chart are left as they were")
        return
    data["peers"] = peer
    data["headline"]["peer"] = peer_headline(peer)
    bench_pareto.write_outputs(data, out)
    report(["--out", str(out)])


def report(argv=None):
    """The report step: the peer section and target row of <out>/summary.md from <out>/pareto.json."""
    ap = argparse.ArgumentParser(description="regenerate the peer section of results/pareto/summary.md")
    ap.add_argument("--out", default="results/pareto")
    args = ap.parse_args(argv)
    out = Path(args.out)
    update_summary(out / "summary.md", json.loads((out / "pareto.json").read_text()))
    print(f"rewrote the generated peer section of {out / 'summary.md'}")


if __name__ == "__main__":
    cmds = {"run": run, "report": report}
    if len(sys.argv) < 2 or sys.argv[1] not in cmds:
        sys.exit(f"usage: {sys.argv[0]} run|report [options]")
    cmds[sys.argv[1]](sys.argv[2:])
