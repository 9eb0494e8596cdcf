"""Validation of the physical quantities both solvers take: one validator per quantity, and the one
pattern every parameter object (RelaxParams, FollowParams, RampParams, ContinuationParams,
ReferenceParams, FoldMapParams) validates its fields with (:func:`check_real`, :func:`check_int`).

The DER (drod.der), the reference (drod.reference), the ramps and the commands all check the
winding number n, the load alpha and the DER's edge count through these, so they accept and
refuse the same values with the same message (a ValueError, which the CLI prints as one line).
"""

from __future__ import annotations

import math
import numbers

__all__ = ["check_n", "check_alpha", "check_segments", "check_real", "check_int"]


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


def check_real(name: str, value, *, low: float | None = None, high: float | None = None, low_open: bool = True,
               high_open: bool = True, finite: bool = True, allow_none: bool = False, prefix: str = ""):
    """``value`` if it is a real number (not a bool) within the bounds: > ``low`` (>= with
    ``low_open`` False), < ``high`` (<= with ``high_open`` False), finite unless ``finite`` is
    False (then only NaN is refused); None passes with ``allow_none``. Otherwise ValueError
    "<prefix><name> must be a ... number ..., got <value>": the one message of every parameter
    object."""
    if value is None and allow_none:
        return value
    ok = (not isinstance(value, bool) and isinstance(value, numbers.Real) and not math.isnan(float(value))
          and (math.isfinite(float(value)) or not finite)
          and (low is None or (float(value) > low if low_open else float(value) >= low))
          and (high is None or (float(value) < high if high_open else float(value) <= high)))
    if not ok:
        if low is not None and high is not None:
            rng = f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        elif low is not None:
            rng = f" {'>' if low_open else '>='} {low:g}"
        elif high is not None:
            rng = f" {'<' if high_open else '<='} {high:g}"
        else:
            rng = ""
        what = "a finite real number" if finite else "a real number"
        raise ValueError(f"{prefix}{name} must be {what}{rng}{' or None' if allow_none else ''}, got {value!r}")
    return value


def check_int(name: str, value, *, low: int = 1, high: int | None = None, allow_none: bool = False, prefix: str = ""):
    """``value`` if it is an integer (not a bool) in [low, high]; None passes with ``allow_none``;
    ValueError otherwise (the message as :func:`check_real`'s)."""
    if value is None and allow_none:
        return value
    if (isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low
            or (high is not None and value > high)):
        rng = f" in [{low}, {high}]" if high is not None else f" >= {low}"
        raise ValueError(f"{prefix}{name} must be an integer{rng}{' or None' if allow_none else ''}, got {value!r}")
    return value
