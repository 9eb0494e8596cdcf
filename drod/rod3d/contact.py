"""Self-contact is NOT modelled by the 3D rod: its strands may pass through each other. This module
only measures how close they come: the smallest distance between non-neighbouring parts of the
centreline, in filament diameters, so that states that pass through themselves are flagged.

"Non-neighbouring": two edges whose midpoints are more than pi d apart along the centreline (d the
filament diameter). Closer than that, a curve whose radius of curvature is at least d/2 (a
filament cannot bend tighter than its own radius) cannot bring its points within d of each other,
so such pairs say nothing about contact. The n-covered rest circle lies on itself (its windings
coincide in the plane): every planar state near the rest shape is flagged. A real coil stacks its
windings side by side; drod's planar model and this 3D rod both ignore that.
"""

from __future__ import annotations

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


def min_distance(nodes, *, diameter: float = DEFAULT_DIAMETER) -> float:
    """Smallest distance between non-neighbouring edges of the centreline ``nodes`` (N+1, 3) [L],
    in filament diameters (inf if no pair is far enough apart along the rod). Below 1 the
    filament would pass through itself."""
    if not (math.isfinite(diameter) and diameter > 0):
        raise ValueError(f"diameter must be a finite number > 0, got {diameter!r}")
    x = np.asarray(nodes, dtype=np.float64)
    N = x.shape[0] - 1
    h = 1.0 / N
    gap = int(math.floor(math.pi * diameter / h)) + 1  # edges whose midpoints are > pi d apart
    i, j = np.triu_indices(N, k=max(gap, 2))
    if i.size == 0:
        return math.inf
    d = segment_distances(x[i], x[i + 1], x[j], x[j + 1])
    return float(np.min(d) / diameter)
