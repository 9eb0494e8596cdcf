"""Validation of the physical quantities both solvers take: one validator per quantity.

The DER (drod.der), the reference (drod.reference), the ramps and the commands all check the
winding number n, the load alpha and the DER's edge count through these, so they accept and
refuse the same values with the same message (a ValueError, which the CLI prints as one line).
"""

from __future__ import annotations

import math
import numbers

__all__ = ["check_n", "check_alpha", "check_segments"]


def check_n(n) -> float:
    """n, the windings of the rest circle: a finite real > 0 (any real: a filament can be cut to
    any length of its rest circle)."""
    if isinstance(n, bool) or not isinstance(n, numbers.Real) or not math.isfinite(float(n)) or float(n) <= 0.0:
        raise ValueError(f"n (number of windings) must be a finite real number > 0, got {n!r}")
    return float(n)


def check_alpha(alpha, name: str = "alpha", *, allow_zero: bool = True) -> float:
    """alpha = rho g L^3 / K, finite and >= 0 (> 0 unless ``allow_zero``): gravity pulls down; a
    negative alpha would be a rod pushed upwards."""
    bad = (isinstance(alpha, bool) or not isinstance(alpha, numbers.Real) or not math.isfinite(float(alpha))
           or float(alpha) < 0 or (float(alpha) == 0 and not allow_zero))
    if bad:
        raise ValueError(f"{name} must be a finite real number {'>=' if allow_zero else '>'} 0, got {alpha!r}")
    return float(alpha)


def check_segments(segments) -> int:
    """The DER's edge count N: an integer >= 2 (whether N resolves the rod is
    drod.der.model.check_resolution's question)."""
    if isinstance(segments, bool) or not isinstance(segments, numbers.Integral) or int(segments) < 2:
        raise ValueError(f"segments must be an integer >= 2, got {segments!r}")
    return int(segments)
