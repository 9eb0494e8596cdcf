"""Load-ramp scenarios: TOML files read with :mod:`tomllib` and validated.

A scenario says which rod to load (``[rod]``), along which path in alpha (``[load]``), with which
relaxation numerics (``[relax]``), how jumps are detected and localised (``[detect]``), and what to
write (``[output]``). Every key is checked: an unknown key, a wrong type or an impossible value is
rejected with one ``ValueError`` line naming the file, the key and the problem. So is a rod too
coarse for its n or for the path's largest alpha (drod.der.model.check_resolution; override with
``[rod] allow_coarse = true``), and what can be known in advance to make a run hang or grow without bound: a path and step implying more than
``max_equilibria`` equilibria (default :data:`MAX_EQUILIBRIA`), a ``fold_tol`` below
:data:`MIN_FOLD_TOL` (a bisection finer than round-off in alpha never ends), and a ``name`` that is
not one plain file name (it names the output directory ``out/<name>``, which a fresh run clears of
drod's files: ``"/tmp/x"`` or ``"../../x"`` would write and delete outside ``out/``; such names are
rejected, not mapped to a safe one, so that two scenarios never share a directory unnoticed and the
directory is the one the name says).

Example (the keys every scenario may hold, with their defaults where they have one)::

    name = "n2-hysteresis"
    [rod]
    n = 2              # windings of the rest circle (real, > 0)
    segments = 100     # DER edges (integer >= 4)
    allow_coarse = false       # run a rod too coarse for its n or the path's largest alpha anyway
    model = "planar"           # "planar" (the planar DER) or "3d" (drod.rod3d: leaves the plane, twists)
    poisson = 0.35             # Poisson's ratio of the 3D rod (torsional stiffness K / (1 + nu))
    diameter = 0.0029          # filament diameter in L for the 3D rod's self-contact distance
    [load]
    path = [0.0, 300.0, 0.0]   # alpha waypoints, ramped in straight pieces (>= 2 values, >= 0)
    step = 2.0                 # largest alpha increment between equilibria (> 0)
    max_equilibria = 100000    # refuse a path and step implying more equilibria than this
    [relax]
    method = "preconditioned"  # relaxation scheme: preconditioned, viscous, kinetic or newton
    tol = 1e-10                # convergence tolerance of each relaxation (drod.relax.RelaxParams)
    max_iterations = 1000000   # iteration cap of each relaxation
    dt_factor = 0.9            # time step as a fraction of the stability bound
    damping = 1.0              # viscous damping as a multiple of critical for the slowest mode
    [detect]
    fold_tol = 1e-6            # relative width of the bracket a jump is localised to (>= 1e-12)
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

from drod.ramp.engine import check_path

__all__ = ["Scenario", "RodSpec", "LoadSpec", "RelaxSpec", "DetectSpec", "OutputSpec", "load_scenario", "parse_scenario",
           "implied_equilibria", "MAX_EQUILIBRIA", "MIN_FOLD_TOL", "MAX_SEGMENTS"]

# Default cap on the equilibria a load path and step imply (sum |b - a| / step over its pieces, a
# lower bound: steps only shrink near folds). 100000 is ~150 times the largest shipped scenario
# (n5-unwinding: 640), ~25 MB of equilibria.csv and at >= ~1 ms per relaxation minutes of work;
# a path such as [0, 1e9] at step 2, or step = 1e-12, would otherwise grow the CSV without bound.
# A scenario may raise it explicitly ([load] max_equilibria).
MAX_EQUILIBRIA = 100_000

# Smallest relative localisation width: the jump bisection halves the alpha step until it is
# below fold_tol * max(alpha, 1). Below a few ulps (2.2e-16 relative) alpha + step rounds to alpha
# and the bisection never ends; 1e-12 is ~4500 ulps (450 after --richardson's tenfold refinement)
# and far below any discretisation error a DER fold has (~1e-4 relative at N = 100).
MIN_FOLD_TOL = 1e-12

# Most DER edges a scenario may ask for: the ramp holds a few tens of arrays of N doubles (state,
# Hessian, tangent, records), ~200 MB at 1e6 edges; 1e9 would exhaust memory before the first step.
# (Every physically useful resolution is far below: N = 10 n is the README's rule.)
MAX_SEGMENTS = 1_000_000

# Longest scenario name (it becomes a directory name; most file systems allow 255 bytes).
_MAX_NAME = 200


def implied_equilibria(path, step: float) -> int:
    """Lower bound on the equilibria a ramp along ``path`` at largest increment ``step`` accepts:
    1 (the rest shape) + sum over the pieces of ceil(|b - a| / step)."""
    return 1 + sum(math.ceil(abs(b - a) / step) for a, b in zip(path, path[1:]))


def _check_name(name: str, src: str) -> None:
    bad = (not name.strip() or name in (".", "..") or any(c in name for c in "/\\") or
           any(ord(c) < 32 or ord(c) == 127 for c in name) or len(name.encode()) > _MAX_NAME)
    if bad:
        raise ValueError(
            f"{_where(src, 'name')} must be a plain file name (no '/', '\\', control characters, "
            f"not '.' or '..', at most {_MAX_NAME} bytes): it names the output directory out/<name>; got {name!r}"
        )


@dataclass(frozen=True)
class RodSpec:
    n: float
    segments: int
    # A rod too coarse for n or for the path's largest alpha (drod.der.model.check_resolution: N >=
    # 10 n, estimated clamp-curvature error <= 5 %) is refused unless this is set.
    allow_coarse: bool = False
    # Which rod: "planar" (the planar DER, drod.der) or "3d" (the 3D rod of drod.rod3d: it may
    # leave the plane and twist). The default keeps every existing scenario as it was.
    model: str = "planar"
    # Poisson's ratio nu of the 3D rod (torsional stiffness K / (1 + nu)); 0.35 for PLA (issue 22).
    poisson: float = 0.35
    # Filament diameter in L for the 3D rod's self-contact distance; None: drod.rod3d.contact's
    # default, the seed's 1.75 mm over 600 mm.
    diameter: float | None = None


# the rod models a scenario may ask for
ROD_MODELS = ("planar", "3d")
_ROD_DEFAULTS = {"model": "planar", "poisson": 0.35, "diameter": None}


@dataclass(frozen=True)
class LoadSpec:
    path: tuple[float, ...]
    step: float
    max_equilibria: int = MAX_EQUILIBRIA  # see MAX_EQUILIBRIA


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
        # the rod keys added with the 3D model appear only when set away from their defaults, so a
        # planar scenario's summary.json and resume fingerprint are what they were before them
        for key, default in _ROD_DEFAULTS.items():
            if d["rod"][key] == default:
                del d["rod"][key]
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
    _check_name(name, src)
    description = _take(data, "description", "str", src, "", default="")

    rod_t = _take(data, "rod", "table", src, "", required=True)
    _no_unknown(rod_t, {"n", "segments", "allow_coarse", "model", "poisson", "diameter"}, src, "rod")
    n = _take(rod_t, "n", "number", src, "rod", required=True)
    _positive(n, "rod.n", src)
    segments = _take(rod_t, "segments", "int", src, "rod", required=True)
    if segments < 4:
        raise ValueError(f"{_where(src, 'rod.segments')} must be an integer >= 4, got {segments!r}")
    if segments > MAX_SEGMENTS:
        raise ValueError(f"{_where(src, 'rod.segments')} = {segments!r} is more than {MAX_SEGMENTS} edges (memory)")

    allow_coarse = _take(rod_t, "allow_coarse", "bool", src, "rod", default=False)
    model = _take(rod_t, "model", "str", src, "rod", default="planar")
    if model not in ROD_MODELS:
        raise ValueError(f"{_where(src, 'rod.model')} must be one of {', '.join(repr(m) for m in ROD_MODELS)}, got {model!r}")
    poisson = _take(rod_t, "poisson", "number", src, "rod", default=0.35)
    if not 0.0 <= poisson <= 0.5:
        raise ValueError(f"{_where(src, 'rod.poisson')} (Poisson's ratio) must be in [0, 0.5], got {poisson!r}")
    diameter = _take(rod_t, "diameter", "number", src, "rod", default=None)
    _positive(diameter, "rod.diameter", src)

    load_t = _take(data, "load", "table", src, "", required=True)
    _no_unknown(load_t, {"path", "step", "max_equilibria"}, src, "load")
    path = _take(load_t, "path", "numbers", src, "load", required=True)
    try:
        path = check_path(path)
    except ValueError as exc:
        raise ValueError(f"{_where(src, 'load.path')} {exc}") from None
    step = _take(load_t, "step", "number", src, "load", required=True)
    _positive(step, "load.step", src)
    max_eq = _take(load_t, "max_equilibria", "int", src, "load", default=MAX_EQUILIBRIA)
    _positive(max_eq, "load.max_equilibria", src)
    implied = implied_equilibria(path, step)
    if implied > max_eq:
        raise ValueError(
            f"{_where(src, 'load.step')} = {step!r} along path {list(path)!r} implies at least {implied} equilibria, "
            f"more than load.max_equilibria = {max_eq}; raise the step (or max_equilibria, if you mean it)"
        )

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
    from drod.der import METHODS

    if relax.method not in METHODS:
        raise ValueError(f"{_where(src, 'relax.method')} must be one of {', '.join(sorted(METHODS))}, got {relax.method!r}")

    detect_t = _take(data, "detect", "table", src, "", default={})
    _no_unknown(detect_t, {"fold_tol", "continuity_tol", "richardson"}, src, "detect")
    detect = DetectSpec(
        fold_tol=_take(detect_t, "fold_tol", "number", src, "detect", default=DetectSpec.fold_tol),
        continuity_tol=_take(detect_t, "continuity_tol", "number", src, "detect", default=DetectSpec.continuity_tol),
        richardson=_take(detect_t, "richardson", "bool", src, "detect", default=False),
    )
    _positive(detect.fold_tol, "detect.fold_tol", src)
    if detect.fold_tol < MIN_FOLD_TOL:
        raise ValueError(
            f"{_where(src, 'detect.fold_tol')} = {detect.fold_tol!r} is below {MIN_FOLD_TOL:g}: a bisection that fine "
            "in alpha is below round-off (one ulp is 2.2e-16 relative) and would never end"
        )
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
    if not allow_coarse:
        # the DER's own resolution rule, checked before any file is written or any work done
        from drod.der.model import check_resolution

        try:
            check_resolution(n, segments, max(path))
        except ValueError as exc:
            raise ValueError(f"{_where(src, 'rod.segments')}: {exc} ([rod] allow_coarse = true)") from None
        except OverflowError:  # the segments needed overflow a float: no resolution is enough
            raise ValueError(
                f"{_where(src, 'rod.n')} = {n!r} with alpha up to {max(path)!r} is beyond any resolution "
                "(the segments needed overflow)"
            ) from None
    return Scenario(
        name=name, description=description, rod=RodSpec(n=n, segments=segments, allow_coarse=allow_coarse,
                                                         model=model, poisson=poisson, diameter=diameter),
        load=LoadSpec(path=path, step=step, max_equilibria=max_eq), relax=relax, detect=detect, reference=reference,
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
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a text (UTF-8) TOML file (byte {exc.start} cannot be decoded)") from None
    except OSError as exc:
        raise ValueError(f"cannot read scenario file {p}: {exc.strerror or type(exc).__name__}") from None
    return parse_scenario(data, source=str(p))
