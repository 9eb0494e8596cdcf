"""How well can any photo fit determine alpha? The information in an ideal centreline.

For every state of the hard benchmark (tests/photoreal/cases.py HARD_STATES) this takes the
reference's stable solution of its piece, moves alpha by +-0.5 % (one percent in all) and
measures how far the filament moves: the displacement field (x, y)(s) in units of L, after
removing what the fit's own nuisance parameters absorb (a translation of the clamp and a rotation
about it: the benchmark gives the scale). What is left is the only signal of a 1 % change of
alpha a photo can carry. With the centreline sampled every pixel of arclength and independent
errors of sigma px per sample, the Cramer-Rao bound on alpha is

    sd(alpha) / alpha = 1 % x sigma / (sqrt(N) r)                                     (CR)

N = L in px, r the rms of the residual displacement (px) per 1 %. (CR) is optimistic twice
over: it assumes a perfect extraction (every turn traced, none lying on another) and white
errors (shading and shadows along the tube correlate them, which only widens it). sigma is
measured: the median rms px residual of the good fits of every held-out set in results/fit.

Writes results/fit/information.md. Run: python tools/fit_information.py
"""

from __future__ import annotations

import glob
import json
import math
import re
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drod.reference.bvp import compute_branch, default_alpha_max  # noqa: E402
from tests.photoreal.cases import HARD_STATES, hard_set  # noqa: E402

S = np.linspace(0.0, 1.0, 4001)
REL = 0.01  # the 1 % of alpha the Done-when asks for


def residual_per_percent(branch, alpha, piece):
    """(rms, max) of the displacement per 1 % of alpha, in units of L, after a least-squares
    translation + rotation about the clamp; None if the piece does not hold alpha(1 +- 0.5 %)."""
    sols = {}
    for f in (1.0 - REL / 2, 1.0 + REL / 2):
        got = [sol for pc, sol in branch.solutions_at(alpha * f) if pc.index == piece]
        if not got:
            return None
        sols[f] = got[0]
    a, b = sols[1.0 - REL / 2], sols[1.0 + REL / 2]
    xa, ya = a.x(S), a.y(S)
    d = np.stack([b.x(S) - xa, b.y(S) - ya], axis=1).ravel()
    x, y = 0.5 * (xa + b.x(S)), 0.5 * (ya + b.y(S))
    one, zero = np.ones_like(x), np.zeros_like(x)
    rigid = np.stack([np.stack([one, zero], 1).ravel(), np.stack([zero, one], 1).ravel(),
                      np.stack([-y, x], 1).ravel()], axis=1)
    coef, *_ = np.linalg.lstsq(rigid, d, rcond=None)
    r = (d - rigid @ coef).reshape(-1, 2)
    mag = np.hypot(r[:, 0], r[:, 1])
    return float(np.sqrt(np.mean(mag**2))), float(mag.max())


def measured_sigma():
    """Median rms residual (px) of the good fits of the held-out sets' jsonl files."""
    vals = []
    for f in sorted(glob.glob(str(ROOT / "results" / "fit" / "hard-held*.jsonl"))):
        for line in open(f):
            r = json.loads(line)
            m = re.search(r"rms ([0-9.]+) px", r.get("last_line", ""))
            if r.get("good") and m:
                vals.append(float(m.group(1)))
    return statistics.median(vals), len(vals)


def main():
    sigma, n_sigma = measured_sigma()
    # the photos' lengths in px, by state, over the default set and the held-out designs of
    # results/fit (the renderer's scale is width_px / diameter: L = 600 mm x width_px / 1.75 mm)
    lpx: dict = {}
    designs = {(1000, 0)}
    for f in glob.glob(str(ROOT / "results" / "fit" / "hard-*.md")):
        designs.update((int(a), int(b)) for a, b in re.findall(r"seed base (\d+), shift (\d+)", open(f).read()))
    for base, shift in sorted(designs):
        for spec in hard_set(base, shift):
            if spec.size is None:
                lpx.setdefault((spec.n, spec.alpha, spec.piece), []).append(
                    spec.length_mm * spec.width_px / spec.diameter_mm)
    rows = []
    branches: dict = {}
    for n, alpha, piece in HARD_STATES:
        if n not in branches:
            branches[n] = compute_branch(n, alpha_max=max(default_alpha_max(n), 700.0))
        got = residual_per_percent(branches[n], alpha, piece)
        ls = sorted(lpx.get((n, alpha, piece), []))
        rows.append((n, alpha, piece, got, ls))
        print(n, alpha, piece, got, (min(ls), max(ls)) if ls else None, flush=True)
    out = ROOT / "results" / "fit" / "information.md"
    lines = [
        "# How much a photo can say about alpha (an ideal centreline)",
        "",
        "From `python tools/fit_information.py` (its docstring gives the method). For each state of",
        "the hard benchmark: the displacement of the filament per 1 % of alpha that no translation",
        "or rotation of the clamp absorbs (rms and max, units of L); the photos' L in px (the",
        "renderer's scale, 600 mm x width_px / 1.75 mm: smallest to largest over the default set and",
        f"the {len(designs) - 1} held-out designs of results/fit); in px, that rms: a centreline bias of",
        "this size in the shape of the change moves alpha by 1 %; and the Cramer-Rao bound (CR) on",
        f"alpha's 95 % half-interval for white errors of sigma = {sigma:.3f} px per px of arclength",
        f"(the median rms residual of {n_sigma} good held-out fits). Both assume every turn traced.",
        "",
        "| n | alpha | piece | rms / max per 1 % (1e-4 L) | L (px) | bias for 1 % (px) | 95 % half-interval, white bound (%) |",
        "|---|---|---|---|---|---|---|",
    ]
    for n, alpha, piece, got, ls in rows:
        if got is None or not ls:
            lines.append(f"| {n:g} | {alpha:g} | {piece} | - | - | - | - |")
            continue
        rms, mx = got
        bound = [1.96 * 100 * REL * sigma / (math.sqrt(L) * rms * L) for L in (ls[-1], ls[0])]
        lines.append(f"| {n:g} | {alpha:g} | {piece} | {1e4 * rms:.3f} / {1e4 * mx:.3f} | "
                     f"{ls[0]:.0f}-{ls[-1]:.0f} | {rms * ls[0]:.3f}-{rms * ls[-1]:.3f} | "
                     f"{bound[0]:.2f}-{bound[1]:.2f} |")
    bias = sorted((got[0] * ls[0], got[0] * ls[-1], n, alpha, piece) for n, alpha, piece, got, ls in rows
                  if got is not None and ls)
    bounds = [1.96 * 100 * REL * sigma / (math.sqrt(ls[0]) * got[0] * ls[0]) for _, _, _, got, ls in rows
              if got is not None and ls]
    lines += ["", f"**Reading.** White errors limit nothing: the bound is at most {max(bounds):.2f} % on any "
              "photo. Bias can: a lamp's shading, a shadow, a turn lying on another displace the found "
              "centreline coherently along whole stretches, and the states where the least such bias "
              "moves alpha by 1 % are " + "; ".join(
                  f"n = {n:g} at {alpha:g} (piece {piece}: {lo:.3f}-{hi:.3f} px)" for lo, hi, n, alpha, piece in bias[:3])
              + "."]
    out.write_text("\n".join(lines) + "\n")
    print("wrote", out)


if __name__ == "__main__":
    main()
