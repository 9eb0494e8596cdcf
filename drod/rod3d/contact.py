"""Self-contact is NOT modelled by the 3D rod: its strands may pass through each other. This module
only measures how close they come: the smallest distance between non-neighbouring parts of the
centreline, in filament diameters, so that states that pass through themselves are flagged.

"Non-neighbouring": two edges whose nearest points are more than w apart along the centreline,
w = max(pi d, pi / kappa_max) with kappa_max the state's largest discrete curvature. By Schur's
comparison theorem an arc of length s <= pi / kappa_max (curvature <= kappa_max) spans a chord of
at least (2 / kappa_max) sin(kappa_max s / 2) >= (2 / pi) s, so points closer along the rod than w
are no closer in space than ~ (2/pi) w: their distance says nothing about contact. (A window of
pi d alone would count edges a few h apart on a coarse rod, whose distance is ~h.)
The n-covered rest circle lies on itself (its windings
coincide in the plane): every planar state near the rest shape is flagged. A real coil stacks its
windings side by side; drod's planar model and this 3D rod both ignore that.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["DEFAULT_DIAMETER", "min_distance", "segment_distances"]

# Filament diameter in units of L: the seed's experiment and the README's fit example, d = 1.75 mm
# over L = 600 mm.
DEFAULT_DIAMETER = 1.75 / 600.0


def segment_distances(p0, p1, q0, q1) -> np.ndarray:
    """Distances between segments [p0, p1] and [q0, q1] (arrays (M, 3)), exact (closest points
    clamped to both segments, Lumelsky's method)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-14 * a * e, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
    # t outside [0, 1]: clamp it and recompute s for that end
    t0, t1 = t < 0.0, t > 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(t0, np.clip(-c / a, 0.0, 1.0), s)
        s = np.where(t1, np.clip((b - c) / a, 0.0, 1.0), s)
    t = np.clip(t, 0.0, 1.0)
    diff = (p0 + s[:, None] * d1) - (q0 + t[:, None] * d2)
    return np.sqrt(np.einsum("ij,ij->i", diff, diff))


@functools.lru_cache(maxsize=64)
def _pairs(N: int, k: int):
    """np.triu_indices(N, k), cached (a ramp asks for the same few a few hundred times)."""
    i, j = np.triu_indices(N, k=k)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


def min_distance(nodes, *, diameter: float = DEFAULT_DIAMETER) -> float:
    """Smallest distance between non-neighbouring edges of the centreline ``nodes`` (N+1, 3) [L],
    in filament diameters (inf if no pair is far enough apart along the rod). Below 1 the
    filament would pass through itself."""
    if not (math.isfinite(diameter) and diameter > 0):
        raise ValueError(f"diameter must be a finite number > 0, got {diameter!r}")
    x = np.asarray(nodes, dtype=np.float64)
    N = x.shape[0] - 1
    h = 1.0 / N
    e = np.diff(x, axis=0)
    t = e / np.linalg.norm(e, axis=1)[:, None]
    turn = np.arctan2(np.linalg.norm(np.cross(t[:-1], t[1:]), axis=1), np.einsum("ij,ij->i", t[:-1], t[1:]))
    kappa_max = float(np.max(turn) / h) if turn.size else 0.0
    if kappa_max * 1.0 < math.pi:  # a rod of unit length turning less than pi cannot come back
        return math.inf
    window = max(math.pi * diameter, math.pi / kappa_max)
    # edges i < j have nearest points (j - i - 1) h apart along the rod at least
    gap = int(math.ceil(window / h - 1e-12)) + 1
    if gap >= N:
        return math.inf
    i, j = _pairs(N, max(gap, 2))
    if i.size == 0:
        return math.inf
    # Only pairs that can hold the minimum get the exact segment distance: every point of an edge
    # lies within |e|/2 <= emax/2 of its midpoint, so d_seg >= d_mid - emax, and d_seg <= d_mid; a
    # pair with d_mid - emax above the smallest d_mid cannot be the closest: the minimum is unchanged.
    mid = 0.5 * (x[:-1] + x[1:])
    emax = float(np.max(np.linalg.norm(e, axis=1)))
    dm = np.sqrt(np.sum((mid[i] - mid[j]) ** 2, axis=1))
    keep = dm - emax <= float(np.min(dm))
    i, j = i[keep], j[keep]
    d = segment_distances(x[i], x[i + 1], x[j], x[j + 1])
    return float(np.min(d) / diameter)
