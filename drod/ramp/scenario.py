"""Load-ramp scenarios: TOML files read with :mod:`tomllib` and validated.

A scenario says which rod to load (``[rod]``), along which path in alpha (``[load]``), with which
relaxation numerics (``[relax]``), how jumps are detected and localised (``[detect]``), and what to
write (``[output]``). Every key is checked: an unknown key, a wrong type or an impossible value is
rejected with one ``ValueError`` line naming the file, the key and the problem.

Example (the keys every scenario may hold, with their defaults where they have one)::

    name = "n2-hysteresis"
    [rod]
    n = 2              # windings of the rest circle (real, > 0)
    segments = 100     # DER edges (integer >= 4)
    [load]
    path = [0.0, 300.0, 0.0]   # alpha waypoints, ramped in straight pieces (>= 2 values, >= 0)
    step = 2.0                 # largest alpha increment between equilibria (> 0)
    [relax]
    method = "preconditioned"  # relaxation scheme: preconditioned, viscous, kinetic or newton
    tol = 1e-10                # convergence tolerance of each relaxation (drod.relax.RelaxParams)
    max_iterations = 1000000   # iteration cap of each relaxation
    dt_factor = 0.9            # time step as a fraction of the stability bound
    damping = 1.0              # viscous damping as a multiple of critical for the slowest mode
    [detect]
    fold_tol = 1e-6            # relative width of the bracket a jump is localised to
    continuity_tol = 0.02      # step control: max curvature deviation from the predictor (1/L)
    richardson = false         # also ramp at 2N; extrapolate fold alphas to N -> infinity
    [reference]
    compare = true             # hold jumps against the reference continuation's folds
    [output]
    rerun = true               # write ramp.rrd
    figures = true             # write ramp.png
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Scenario", "RodSpec", "LoadSpec", "RelaxSpec", "DetectSpec", "OutputSpec", "load_scenario", "parse_scenario"]


@dataclass(frozen=True)
class RodSpec:
    n: float
    segments: int


@dataclass(frozen=True)
class LoadSpec:
    path: tuple[float, ...]
    step: float


@dataclass(frozen=True)
class RelaxSpec:
    # Defaults mirror drod.relax.RelaxParams; None means "use RelaxParams' default".
    method: str = "preconditioned"
    tol: float | None = None
    max_iterations: int | None = None
    dt_factor: float | None = None
    damping: float | None = None


@dataclass(frozen=True)
class DetectSpec:
    # Relative width of the alpha bracket a jump is localised to. 1e-6 is two orders below the
    # DER's own discretisation error in fold alpha at N = 100 (~1e-4 relative, O(1/N^2)), so the
    # localisation never dominates the comparison with the reference.
    fold_tol: float = 1e-6
    # Step control of the ramp (see drod.ramp.RampParams.continuity_tol for why 0.02).
    continuity_tol: float = 0.02
    # Also ramp at 2N and extrapolate each fold alpha to N -> infinity (Richardson, second order).
    richardson: bool = False


@dataclass(frozen=True)
class ReferenceSpec:
    compare: bool = True


@dataclass(frozen=True)
class OutputSpec:
    rerun: bool = True
    figures: bool = True


@dataclass(frozen=True)
class Scenario:
    name: str
    rod: RodSpec
    load: LoadSpec
    relax: RelaxSpec = field(default_factory=RelaxSpec)
    detect: DetectSpec = field(default_factory=DetectSpec)
    reference: ReferenceSpec = field(default_factory=ReferenceSpec)
    output: OutputSpec = field(default_factory=OutputSpec)
    description: str = ""
    source: str = ""  # the file it was read from, for messages

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["load"]["path"] = list(self.load.path)
        return d


# ---------------------------------------------------------------------------------------------
# validation helpers: each raises ValueError("<where>: <key> ...") in one line

def _where(src: str, key: str) -> str:
    return f"{src}: '{key}'" if src else f"'{key}'"


def _take(table: dict, key: str, kind: str, src: str, section: str, *, required: bool = False, default=None):
    full = f"{section}.{key}" if section else key
    if key not in table:
        if required:
            raise ValueError(f"{_where(src, full)} is missing")
        return default
    value = table[key]
    if kind == "number":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{_where(src, full)} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{_where(src, full)} must be finite, got {value!r}")
    elif kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{_where(src, full)} must be an integer, got {value!r}")
    elif kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{_where(src, full)} must be true or false, got {value!r}")
    elif kind == "str":
        if not isinstance(value, str):
            raise ValueError(f"{_where(src, full)} must be a string, got {value!r}")
    elif kind == "table":
        if not isinstance(value, dict):
            raise ValueError(f"{_where(src, full)} must be a table ([{full}])")
    elif kind == "numbers":
        if not isinstance(value, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
        ):
            raise ValueError(f"{_where(src, full)} must be a list of numbers, got {value!r}")
        value = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in value):
            raise ValueError(f"{_where(src, full)} must hold finite numbers, got {list(value)!r}")
    return value


def _no_unknown(table: dict, allowed: set[str], src: str, section: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        where = f"[{section}]" if section else "top level"
        raise ValueError(
            f"{src + ': ' if src else ''}unknown key '{unknown[0]}' in {where} (allowed: {', '.join(sorted(allowed))})"
        )


def _positive(value, key: str, src: str, *, strict: bool = True) -> None:
    if value is not None and (value <= 0 if strict else value < 0):
        raise ValueError(f"{_where(src, key)} must be {'> 0' if strict else '>= 0'}, got {value!r}")


def parse_scenario(data: dict[str, Any], *, source: str = "") -> Scenario:
    """Validate a parsed TOML document and build a :class:`Scenario` (ValueError on bad input)."""
    src = source
    _no_unknown(data, {"name", "description", "rod", "load", "relax", "detect", "reference", "output"}, src, "")
    name = _take(data, "name", "str", src, "", required=True)
    if not name.strip():
        raise ValueError(f"{_where(src, 'name')} must not be empty")
    description = _take(data, "description", "str", src, "", default="")

    rod_t = _take(data, "rod", "table", src, "", required=True)
    _no_unknown(rod_t, {"n", "segments"}, src, "rod")
    n = _take(rod_t, "n", "number", src, "rod", required=True)
    _positive(n, "rod.n", src)
    segments = _take(rod_t, "segments", "int", src, "rod", required=True)
    if segments < 4:
        raise ValueError(f"{_where(src, 'rod.segments')} must be an integer >= 4, got {segments!r}")

    load_t = _take(data, "load", "table", src, "", required=True)
    _no_unknown(load_t, {"path", "step"}, src, "load")
    path = _take(load_t, "path", "numbers", src, "load", required=True)
    if len(path) < 2:
        raise ValueError(f"{_where(src, 'load.path')} needs at least two alpha waypoints, got {list(path)!r}")
    if path[0] != 0.0:
        raise ValueError(
            f"{_where(src, 'load.path')} must start at 0 (the rest shape is the only state known without a ramp), got {path[0]!r}"
        )
    if any(a < 0 for a in path):
        raise ValueError(f"{_where(src, 'load.path')} holds a negative alpha (gravity cannot pull upwards here): {list(path)!r}")
    if any(a == b for a, b in zip(path, path[1:])):
        raise ValueError(f"{_where(src, 'load.path')} repeats a waypoint (a piece of zero length): {list(path)!r}")
    step = _take(load_t, "step", "number", src, "load", required=True)
    _positive(step, "load.step", src)

    relax_t = _take(data, "relax", "table", src, "", default={})
    _no_unknown(relax_t, {"method", "tol", "max_iterations", "dt_factor", "damping"}, src, "relax")
    relax = RelaxSpec(
        method=_take(relax_t, "method", "str", src, "relax", default=RelaxSpec.method),
        tol=_take(relax_t, "tol", "number", src, "relax"),
        max_iterations=_take(relax_t, "max_iterations", "int", src, "relax"),
        dt_factor=_take(relax_t, "dt_factor", "number", src, "relax"),
        damping=_take(relax_t, "damping", "number", src, "relax"),
    )
    for key in ("tol", "max_iterations", "dt_factor", "damping"):
        _positive(getattr(relax, key), f"relax.{key}", src)

    detect_t = _take(data, "detect", "table", src, "", default={})
    _no_unknown(detect_t, {"fold_tol", "continuity_tol", "richardson"}, src, "detect")
    detect = DetectSpec(
        fold_tol=_take(detect_t, "fold_tol", "number", src, "detect", default=DetectSpec.fold_tol),
        continuity_tol=_take(detect_t, "continuity_tol", "number", src, "detect", default=DetectSpec.continuity_tol),
        richardson=_take(detect_t, "richardson", "bool", src, "detect", default=False),
    )
    _positive(detect.fold_tol, "detect.fold_tol", src)
    if detect.fold_tol >= 0.1:
        raise ValueError(f"{_where(src, 'detect.fold_tol')} is relative and must be < 0.1, got {detect.fold_tol!r}")
    _positive(detect.continuity_tol, "detect.continuity_tol", src)

    ref_t = _take(data, "reference", "table", src, "", default={})
    _no_unknown(ref_t, {"compare"}, src, "reference")
    reference = ReferenceSpec(compare=_take(ref_t, "compare", "bool", src, "reference", default=True))

    out_t = _take(data, "output", "table", src, "", default={})
    _no_unknown(out_t, {"rerun", "figures"}, src, "output")
    output = OutputSpec(
        rerun=_take(out_t, "rerun", "bool", src, "output", default=True),
        figures=_take(out_t, "figures", "bool", src, "output", default=True),
    )
    return Scenario(
        name=name, description=description, rod=RodSpec(n=n, segments=segments),
        load=LoadSpec(path=path, step=step), relax=relax, detect=detect, reference=reference,
        output=output, source=src,
    )


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; ValueError (one line) if it is missing or malformed."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"scenario file not found: {p}")
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{p}: not valid TOML ({exc})") from None
    return parse_scenario(data, source=str(p))
