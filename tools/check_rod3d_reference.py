"""The 3D rod's out-of-plane instability load against the reference's continuum onset (issue 22's
``drod.reference.out_of_plane_onsets``, module drod/reference/out_of_plane.py, written in parallel):
the convergence order of |alpha_N - alpha_ref| for N, 2N, 4N, n = 2 and 3, nu = 0 and 0.35.

    python tools/check_rod3d_reference.py            # writes results/rod3d/reference_check.md

Until that module is merged this tool says so and exits 2 (it is a tool, not a test: the tests
hold the onset's self-convergence, tests/test_rod3d.py). To enable it as a test at merge, call
``compare(n, Ns, nu)`` from a test and assert 1.8 <= order <= 2.2.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from drod.rod3d.onset import out_of_plane_onset

CASES = [(2, (50, 100, 200)), (3, (40, 80, 160))]


def reference_onset(n: float, nu: float) -> float:
    """The first load where the reference's lowest out-of-plane eigenvalue crosses zero on the
    branch from the rest shape."""
    from drod.reference import compute_branch, out_of_plane_onsets  # issue 22's public names

    branch = compute_branch(n, alpha_max=250.0 if n <= 2 else 350.0)
    res = out_of_plane_onsets(branch, poisson=nu)
    if not res.success:
        raise RuntimeError(f"reference onsets for n = {n:g}, nu = {nu:g}: {res.message}")
    return float(next(o.alpha for o in res.onsets if o.kind == "loss"))


def compare(n: float, Ns, nu: float) -> dict:
    ref = reference_onset(n, nu)
    alphas = [out_of_plane_onset(n, N, poisson=nu).alpha for N in Ns]
    errs = [abs(a - ref) for a in alphas]
    orders = [math.log2(errs[k] / errs[k + 1]) for k in range(len(errs) - 1)]
    return {"n": n, "nu": nu, "reference": ref, "N": list(Ns), "alpha": alphas, "error": errs, "order": orders}


def main() -> int:
    try:
        import drod.reference as R

        R.out_of_plane_onsets  # noqa: B018
    except (ImportError, AttributeError):
        print("drod.reference.out_of_plane_onsets is not available in this tree (issue 22 not merged): "
              "nothing to compare", file=sys.stderr)
        return 2
    lines = ["# The 3D rod's out-of-plane onset against the reference (issue 22)", "",
             "`python tools/check_rod3d_reference.py`", "",
             "| n | nu | reference | N | alpha_N | error | order |", "|---|---|---|---|---|---|---|"]
    for n, Ns in CASES:
        for nu in (0.0, 0.35):
            c = compare(n, Ns, nu)
            for k, N in enumerate(c["N"]):
                order = "" if k == 0 else f"{c['order'][k - 1]:.3f}"
                lines.append(f"| {n} | {nu} | {c['reference']:.10g} | {N} | {c['alpha'][k]:.10g} | "
                             f"{c['error'][k]:.3e} | {order} |")
    out = Path("results/rod3d/reference_check.md")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
