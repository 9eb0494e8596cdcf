"""Write the README's example series for ``drod fit-series``: digitised centrelines of one
material (E = 1.2 GPa, d = 1.75 mm, rho = 1240 kg/m^3) at n = 1.5, 2, 3, each an equilibrium of
theta'' = alpha (1 - s) cos theta, theta(0) = 0, theta'(1) = -2 pi n solved with scipy's
solve_bvp (continued from the rest shape; independent of drod's fit and of drod.reference),
placed at 2 px/mm with a tilt, an offset and 0.5 px of noise, and a series.toml listing them
(the scale not given: fitted).

    python tools/series_example.py [DIR]      # default results/fit/series
    drod fit-series DIR/series.toml --out DIR/out
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

RHO, D_MM, E_TRUE, G, PX_PER_MM = 1240.0, 1.75, 1.2e9, 9.80665, 2.0
# name, n, alpha (on the stable piece connected to the rest shape), tilt (deg)
PHOTOS = [("n15", 1.5, 40.0, 2.0), ("n2", 2.0, 100.0, -1.5), ("n3", 3.0, 200.0, 3.0)]


def length_mm(alpha):
    return 1e3 * (alpha * E_TRUE * (D_MM * 1e-3) ** 2 / (16 * RHO * G)) ** (1.0 / 3.0)


def shape(n, alpha):
    from scipy.integrate import solve_bvp

    s = np.linspace(0.0, 1.0, 801)
    k = 2 * math.pi * n
    y = np.vstack([-k * s, -k * np.ones_like(s), np.sin(k * s) / k, (np.cos(k * s) - 1) / k])
    for a in np.linspace(0.0, alpha, 41)[1:]:
        sol = solve_bvp(lambda t, u, a=a: np.vstack([u[1], a * (1 - t) * np.cos(u[0]), np.cos(u[0]), np.sin(u[0])]),
                        lambda ya, yb: np.array([ya[0], yb[1] + k, ya[2], ya[3]]), s, y, tol=1e-6, max_nodes=100000)
        if not sol.success:
            raise SystemExit(f"solve_bvp failed at n = {n}, alpha = {a}: {sol.message}")
        s, y = sol.x, sol.y
    return sol.sol


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# E = {E_TRUE:g} Pa, d = {D_MM} mm: alpha = 16 rho g L^3 / (E d^2); written by tools/series_example.py",
             f"density = {RHO}", ""]
    for i, (name, n, alpha, tilt) in enumerate(PHOTOS):
        L = length_mm(alpha)
        kpx = L * PX_PER_MM
        m = shape(n, alpha)(np.linspace(0.0, 1.0, int(kpx / 2.0)))[2:]
        c, s = math.cos(math.radians(tilt)), math.sin(math.radians(tilt))
        rng = np.random.default_rng(i)
        x = 0.6 * kpx + kpx * (c * m[0] - s * m[1]) + rng.normal(0, 0.5, m.shape[1])
        y = 0.1 * kpx - kpx * (s * m[0] + c * m[1]) + rng.normal(0, 0.5, m.shape[1])
        np.savetxt(out / f"{name}.csv", np.stack([x, y], axis=1), delimiter=",", header="x,y", comments="", fmt="%.3f")
        lines += [f"[[photo]]  # true alpha = {alpha:g}", f'file = "{name}.csv"', f"n = {n}",
                  f"length_mm = {L:.1f}", f"diameter_mm = {D_MM}", ""]
    (out / "series.toml").write_text("\n".join(lines))
    print(f"wrote {out}/series.toml and {', '.join(p[0] + '.csv' for p in PHOTOS)}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("results/fit/series"))
