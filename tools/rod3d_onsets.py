"""The out-of-plane instability load of the planar branch from the rest shape, seen by the 3D rod
(drod.rod3d.onset.out_of_plane_onset: the planar DER's states, the 3D Hessian's out-of-plane block),
for n = 2 and 3, nu = 0 and 0.35, at N, 2N, 4N, 8N: observed orders and a Richardson estimate
(alpha_2N + (alpha_2N - alpha_N) / 3 from the two finest), beside the planar branch's first fold.

    python tools/rod3d_onsets.py        # writes results/rod3d/onsets.md (~1 min CPU)
"""

from __future__ import annotations

import math
from pathlib import Path

from drod.rod3d.onset import out_of_plane_onset

# first (upper) fold of the planar branch from the rest shape, N -> infinity (README table,
# results/reference/folds.md)
FIRST_FOLD = {2: 180.532, 3: 299.333}
CASES = [(2, (25, 50, 100, 200)), (3, (40, 80, 160, 320))]


def main() -> int:
    lines = ["# Out-of-plane onset of the planar branch (3D rod, drod.rod3d)", "",
             "`python tools/rod3d_onsets.py`: the load where the lowest eigenvalue of the 3D Hessian's "
             "out-of-plane block (tilt and twist) crosses zero along the planar DER's branch from the rest "
             "shape (located to 1e-9 in alpha); orders from successive differences.", "",
             "| n | nu | N | onset alpha_N | order | Richardson | first planar fold |", "|---|---|---|---|---|---|---|"]
    for n, Ns in CASES:
        for nu in (0.0, 0.35):
            a = [out_of_plane_onset(n, N, poisson=nu).alpha for N in Ns]
            rich = a[-1] + (a[-1] - a[-2]) / 3.0
            for k, N in enumerate(Ns):
                order = "" if k < 2 else f"{math.log2((a[k - 1] - a[k - 2]) / (a[k] - a[k - 1])):.3f}"
                last = k == len(Ns) - 1
                lines.append(f"| {n} | {nu} | {N} | {a[k]:.8f} | {order} | {f'{rich:.4f}' if last else ''} | "
                             f"{FIRST_FOLD[n] if last else ''} |")
    out = Path("results/rod3d/onsets.md")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
