"""The host side of the Warp kernel layer: initialisation, workspaces, recorded launches and the
typed calls the rest of drod uses (:func:`relax_rods`, :func:`follow_rods`, :func:`thomas_solve`,
:func:`min_eigenvalue`, :func:`inertia`). The kernels themselves are drod/der/kernels.py; this
module is the only other one that imports warp.

Layout: a batch of B independent rods is stored ragged. Rod b owns entries
``offsets[b] .. offsets[b+1]-1`` of every per-edge array (phi, velocity, gradient, mass, scratch);
per-rod scalars (kappa0, alpha, dt, damping, ...) are arrays of length B (see drod/der/kernels.py).
"""

from __future__ import annotations

import collections
import math
import os
import re
import sys
import tempfile
import threading
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from drod.der import kernels as K
from drod.der.kernels import DEVICE, FOLLOW_NAMES, METHOD_NAMES, STATUS_NAMES, TRIDIAGONAL_METHODS

__all__ = ["init", "init_warp", "KernelSettings", "RodBatch", "RelaxOutput", "relax_rods", "FollowSettings", "FollowOutput",
           "follow_rods", "thomas_solve", "min_eigenvalue", "inertia", "filter_native_stderr", "status_name", "METHOD_NAMES",
           "TRIDIAGONAL_METHODS", "STATUS_NAMES"]

# ---------------------------------------------------------------------------------------------
# Initialisation
# ---------------------------------------------------------------------------------------------
_init_lock = threading.Lock()
_initialised = False
# the one line Warp's native library prints on machines without a GPU driver (drod is CPU only)
CUDA_DRIVER_WARNING = re.compile(rb"^Warp CUDA warning: Could not find or load the NVIDIA CUDA driver.*$")


def filter_native_stderr(fn, pattern: "re.Pattern[bytes]" = CUDA_DRIVER_WARNING):
    """``fn()`` with what native code writes to file descriptor 2 meanwhile caught in a temporary
    file, then written back to fd 2 except the lines matching ``pattern``: nothing else is lost (a
    thread's output during the call is delayed, not dropped; a file, not a pipe, so a long message
    cannot block). Returns fn's value; its exceptions propagate (after the write-back)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2 (embedded interpreters): nothing to filter
        return fn()
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            return fn()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            kept = [line for line in tmp.read().splitlines(keepends=True) if not pattern.match(line.rstrip(b"\r\n"))]
            if kept:
                os.write(2, b"".join(kept))


def init() -> None:
    """Initialise Warp once (idempotent, thread-safe) and compile/load the kernels of
    drod/der/kernels.py. Warp's native CUDA-driver warning (drod only uses the CPU) is filtered out
    of stderr during ``wp.init()`` by :func:`filter_native_stderr`; everything else written there
    passes."""
    global _initialised
    if _initialised:
        return
    with _init_lock:
        if _initialised:
            return
        init_warp()
        wp.load_module(K, device=DEVICE)
        _initialised = True


def init_warp() -> None:
    """Initialise Warp itself once (idempotent), quietly: what every kernel module of drod needs
    before its first launch (drod.der here, drod.rod3d's launch module too)."""
    # Warp's greeting and per-module "compiled/loaded" lines are INFO messages (warnings still
    # show); set on first use, not at import, so that importing drod changes nothing global
    wp.config.log_level = wp.LOG_WARNING
    filter_native_stderr(wp.init)  # wp.init itself returns at once once Warp is up


# ---------------------------------------------------------------------------------------------
# Typed calls
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KernelSettings:
    """The scalars of one relaxation launch (validated upstream by drod.der.relax.RelaxParams)."""

    method: str
    tol: float
    max_iterations: int
    check_interval: int
    divergence_factor: float
    momentum: float
    pivot_floor: float
    max_backtracks: int
    newton_max_step: float


@dataclass(frozen=True)
class RodBatch:
    """Per-rod inputs of one launch: ``sizes`` (B,) edge counts; ``kappa0``, ``alpha``, ``dt``,
    ``damping``, ``lam`` (B,) floats (dt/damping/lam used by the explicit methods only); ``phi0``
    and ``mass`` concatenated per-edge arrays (sum(sizes),); ``observe`` (B,) what to compute at
    the end state besides energy and inertia: 0 nothing, 1 the tangent, 2 the tangent and the
    lowest eigenvalue."""

    sizes: tuple
    kappa0: np.ndarray
    alpha: np.ndarray
    dt: np.ndarray
    damping: np.ndarray
    lam: np.ndarray
    phi0: np.ndarray
    mass: np.ndarray
    observe: np.ndarray


@dataclass
class RelaxOutput:
    """Per-rod results of one launch: ``status`` names (see STATUS_NAMES), iterations, residual
    [rad], energy, kinetic energy, inertia (Hessian eigenvalues <= 0), min_eigenvalue (of H/h; NaN
    unless observed), each (B,); ``phi`` and ``tangent`` (dphi/dalpha; NaN unless observed or where
    H is singular) concatenated (sum(sizes),); ``offsets`` (B+1,); ``trace`` (B, K) or None;
    ``wall_s`` the launch's wall time."""

    status: list
    iterations: np.ndarray
    residual: np.ndarray
    energy: np.ndarray
    kinetic: np.ndarray
    inertia: np.ndarray
    min_eigenvalue: np.ndarray
    phi: np.ndarray
    tangent: np.ndarray
    offsets: np.ndarray
    trace: np.ndarray | None
    wall_s: float


class _Workspace:
    """Warp arrays of one batch layout (rod sizes), reused across launches of the same layout.

    CPU Warp arrays share memory with their ``.numpy()`` views, so inputs are written in place
    instead of allocating ~20 arrays per relaxation (the dominant cost of a warm-started relax at
    N = 100 before caching). One cache per thread (relax_batch may run chunks concurrently).
    """

    PER_ROD = ("kappa0", "alpha", "dt", "damping", "lam", "res", "e", "ke", "min_eig", "f_alpha")
    PER_ROD_INT = ("status", "iters", "inertia", "observe", "f_status", "f_steps", "f_rejected", "f_newton")
    PER_EDGE = ("mass", "inv_mass", "phi", "vel", "grad", "hd", "he", "cp", "dp", "trial", "tangent",
                "acc", "t_acc", "t2_acc", "t_new", "t2_new")

    def __init__(self, sizes: tuple):
        B = len(sizes)
        offsets = np.zeros(B + 1, dtype=np.int32)
        offsets[1:] = np.cumsum(sizes)
        self.offsets_np = offsets
        z = lambda n, dtype=wp.float64: wp.zeros(n, dtype=dtype, device=DEVICE)  # noqa: E731
        self.offsets = wp.array(offsets, dtype=wp.int32, device=DEVICE)
        self.rod = {k: z(B) for k in self.PER_ROD}
        self.ints = {k: z(B, wp.int32) for k in self.PER_ROD_INT}
        self.status, self.iters, self.inertia, self.observe = (self.ints[k] for k in self.PER_ROD_INT[:4])
        self.edge = {k: z(int(offsets[-1])) for k in self.PER_EDGE}
        self.trace = z(1)
        # CPU Warp arrays' numpy views alias their memory and never move: take them once
        # (wp.array.numpy() costs ~10 us, ~30 calls per relaxation otherwise)
        self.np_edge = {k: a.numpy() for k, a in self.edge.items()}
        self.np_rod = {k: a.numpy() for k, a in self.rod.items()}
        self.np_status, self.np_iters, self.np_inertia = self.status.numpy(), self.iters.numpy(), self.inertia.numpy()
        self.np_observe = self.observe.numpy()
        self.np_ints = {k: a.numpy() for k, a in self.ints.items()}
        # the kernels' argument structs, filled once: a launch passes these, never arrays by position
        self.rods = K.RodArrays()
        for name in ("kappa0", "alpha", "dt", "damping", "lam"):
            setattr(self.rods, name, self.rod[name])
        for name in ("mass", "inv_mass", "phi", "vel", "grad", "hd", "he", "cp", "dp", "trial", "acc", "t_acc",
                     "t2_acc", "t_new", "t2_new"):
            setattr(self.rods, name, self.edge[name])
        self.rods.offsets, self.rods.observe = self.offsets, self.observe
        self.out = self.relax_out(self.trace)
        self.follow_out = K.FollowOut()
        self.follow_out.alpha = self.rod["f_alpha"]
        for field_ in ("status", "steps", "rejected", "newton"):
            setattr(self.follow_out, field_, self.ints["f_" + field_])
        self.commands = {}  # recorded launches, keyed by their scalar arguments


    def relax_out(self, trace) -> "K.RelaxOut":
        """The RelaxOut struct of this workspace's output arrays, with ``trace`` as its trace."""
        out = K.RelaxOut()
        out.status, out.iterations, out.inertia = self.status, self.iters, self.inertia
        for field_, name in (("residual", "res"), ("energy", "e"), ("kinetic", "ke"), ("min_eig", "min_eig")):
            setattr(out, field_, self.rod[name])
        out.tangent, out.trace = self.edge["tangent"], trace
        return out


_local = threading.local()
# a ramp uses one layout; bound the memory of sweeps over N and of batches
_WORKSPACES_PER_THREAD = 16


def _per_thread(cache_name: str, key, make):
    """The object ``make()`` for ``key`` in this thread's LRU cache ``cache_name`` (at most
    _WORKSPACES_PER_THREAD entries): the one cache of the workspaces and the single-system scratch
    (one per thread: relax_batch(threads=2) launches from two threads)."""
    cache = getattr(_local, cache_name, None)
    if cache is None:
        cache = collections.OrderedDict()
        setattr(_local, cache_name, cache)
    obj = cache.get(key)
    if obj is None:
        obj = cache[key] = make()
        while len(cache) > _WORKSPACES_PER_THREAD:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return obj


def _workspace(sizes: tuple) -> _Workspace:
    return _per_thread("workspaces", sizes, lambda: _Workspace(sizes))


def status_name(names: dict, code, what: str) -> str:
    """The name of a kernel's status code; a code the host does not know is a bug, never a silent
    "diverged" (issue 19.6)."""
    name = names.get(int(code))
    if name is None:
        raise RuntimeError(f"the {what} kernel wrote status code {int(code)}, which is none of {sorted(names)}")
    return name


def _load_batch(batch: RodBatch) -> "_Workspace":
    """The workspace of this batch layout with the batch's inputs written in."""
    init()
    ws = _workspace(tuple(int(n) for n in batch.sizes))
    pe, pr = ws.np_edge, ws.np_rod
    pe["phi"][:] = batch.phi0
    pe["mass"][:] = batch.mass
    pe["vel"][:] = 0.0
    pe["tangent"][:] = math.nan
    pr["kappa0"][:] = batch.kappa0
    pr["alpha"][:] = batch.alpha
    pr["min_eig"][:] = math.nan
    ws.np_observe[:] = batch.observe
    return ws


_structs: dict = {}


def _relax_settings(settings: "KernelSettings") -> "K.RelaxSettings":
    """The launch's RelaxSettings struct for ``settings`` (one per distinct settings: a recorded
    launch holds the struct it was recorded with)."""
    st = _structs.get(settings)
    if st is None:
        st = K.RelaxSettings()
        st.method = METHOD_NAMES[settings.method]
        st.tol = float(settings.tol)
        st.max_iterations = int(settings.max_iterations)
        st.check_interval = int(settings.check_interval)
        st.divergence_factor = float(settings.divergence_factor)
        st.momentum = float(settings.momentum)
        st.pivot_floor_rel = float(settings.pivot_floor)
        st.max_backtracks = int(settings.max_backtracks)
        st.max_step = float(settings.newton_max_step)
        _structs[settings] = st
    return st


def _path_settings(follow: "FollowSettings") -> "K.PathSettings":
    st = _structs.get(follow)
    if st is None:
        st = K.PathSettings()
        st.continuity_tol = float(follow.continuity_tol)
        st.first_step = float(follow.first_step)
        st.min_step = float(follow.min_step)
        st.max_steps = int(follow.max_steps)
        st.growth = float(follow.growth)
        st.max_newton = int(follow.max_newton)
        st.contraction = float(follow.contraction)
        _structs[follow] = st
    return st


def _run(ws: "_Workspace", kernel, B: int, inputs: list, *, settings: tuple, record: bool = True) -> float:
    """Launch ``kernel`` over the batch; returns the launch's wall time.

    ``inputs`` are the workspace's structs (ws.rods, ws.out, ...), the settings structs and any
    remaining scalars. A recorded launch replays without re-packing the arguments (a third of the
    Python cost of a warm-started relax at N = 100); the structs hold the workspace's arrays, so
    only the settings (the host dataclasses behind their structs) and the scalars key it."""
    key = (kernel.key, B) + settings + tuple(x for x in inputs if isinstance(x, (int, float)))
    cmd = ws.commands.get(key) if record else None
    if cmd is None:
        cmd = wp.launch(kernel, dim=B, inputs=inputs, device=DEVICE, record_cmd=True)
        if record:
            ws.commands[key] = cmd
    t0 = time.perf_counter()
    cmd.launch()
    wp.synchronize_device(DEVICE)
    return time.perf_counter() - t0


def _relax_output(ws: "_Workspace", B: int, wall: float, trace_len: int = 0, names: dict = STATUS_NAMES,
                  trace=None) -> RelaxOutput:
    pe, pr = ws.np_edge, ws.np_rod
    return RelaxOutput(
        status=[status_name(names, s, "relaxation") for s in ws.np_status],
        iterations=ws.np_iters.copy(), residual=pr["res"].copy(), energy=pr["e"].copy(),
        kinetic=pr["ke"].copy(), inertia=ws.np_inertia.copy(), min_eigenvalue=pr["min_eig"].copy(),
        phi=pe["phi"].copy(), tangent=pe["tangent"].copy(), offsets=ws.offsets_np.copy(),
        trace=trace.numpy().reshape(B, trace_len).copy() if trace_len else None, wall_s=wall,
    )


def relax_rods(batch: RodBatch, settings: KernelSettings, *, trace_len: int = 0) -> RelaxOutput:
    """Relax a batch of rods in one launch (one rod per thread); ``trace_len`` = K > 0 (tridiagonal
    methods only) records the energy after each of the first K steps."""
    ws = _load_batch(batch)
    B = len(batch.sizes)
    pe, pr = ws.np_edge, ws.np_rod
    tridiagonal = settings.method in TRIDIAGONAL_METHODS
    out, trace = ws.out, None
    if trace_len:
        # a traced launch (never recorded) writes its own trace array, through its own struct
        trace = wp.full(B * trace_len, math.nan, dtype=wp.float64, device=DEVICE)
        out = ws.relax_out(trace)
    if tridiagonal:
        kernel = K.newton_relax_kernel
        inputs = [ws.rods, _relax_settings(settings), out, int(trace_len)]
    else:
        kernel = K.relax_kernel
        pr["dt"][:] = batch.dt
        pr["damping"][:] = batch.damping
        pr["lam"][:] = batch.lam
        pe["inv_mass"][:] = 1.0 / batch.mass
        inputs = [ws.rods, _relax_settings(settings), out]
    wall = _run(ws, kernel, B, inputs, settings=(settings,), record=not trace_len)
    return _relax_output(ws, B, wall, trace_len, trace=trace)


@dataclass(frozen=True)
class FollowSettings:
    """The scalars of follow_kernel's path (validated upstream by drod.der.relax.FollowParams):
    ``first_step`` is a multiple of the branch's load scale at rest, ``min_step`` a fraction of each
    rod's target load."""

    continuity_tol: float
    first_step: float
    min_step: float
    max_steps: int
    growth: float
    max_newton: int
    contraction: float


@dataclass
class FollowOutput:
    """Per-rod results of one follow launch: ``relax`` the relaxation at the target (meaningful where
    ``follow`` is "reached"); ``follow`` (B,) names (FOLLOW_NAMES); ``alpha_reached`` the last
    accepted load, ``steps`` / ``rejected`` the accepted and rejected load steps, ``newton`` the
    Newton steps of the path (each (B,))."""

    relax: RelaxOutput
    follow: list
    alpha_reached: np.ndarray
    steps: np.ndarray
    rejected: np.ndarray
    newton: np.ndarray


def follow_rods(batch: RodBatch, settings: KernelSettings, follow: FollowSettings) -> FollowOutput:
    """Follow each rod's branch from the rest shape (``batch.phi0``, an equilibrium at alpha = 0) to
    its load ``batch.alpha`` and relax it there (tridiagonal methods), one launch (follow_kernel)."""
    if settings.method not in TRIDIAGONAL_METHODS:
        raise ValueError(f"follow_rods relaxes with the tridiagonal methods {TRIDIAGONAL_METHODS}, not {settings.method!r}")
    ws = _load_batch(batch)
    B = len(batch.sizes)
    inputs = [ws.rods, _relax_settings(settings), _path_settings(follow), ws.out, ws.follow_out]
    wall = _run(ws, K.follow_kernel, B, inputs, settings=(settings, follow))
    ni = ws.np_ints
    # a rod whose path did not reach its target is not relaxed there: its status stays "running"
    relaxed = {**STATUS_NAMES, K.STATUS_RUNNING: "not_relaxed"}
    return FollowOutput(relax=_relax_output(ws, B, wall, names=relaxed), follow=[status_name(FOLLOW_NAMES, s, "follow") for s in ni["f_status"]],
                        alpha_reached=ws.np_rod["f_alpha"].copy(), steps=ni["f_steps"].copy(),
                        rejected=ni["f_rejected"].copy(), newton=ni["f_newton"].copy())


# Scratch arrays of the single-system calls, per size and per thread (a ramp calls them ~10^3 times
# at one N; relax_batch(threads=2) calls them from two threads).
def _scratch(n: int) -> dict:
    def make():
        z = lambda k, dt=wp.float64: wp.zeros(k, dtype=dt, device=DEVICE)  # noqa: E731
        ws = {"d": z(n), "e": z(n), "b": z(n), "cp": z(n), "x": z(n), "out": z(1), "inertia": z(1, wp.int32)}
        ws["np"] = {k: a.numpy() for k, a in list(ws.items())}  # aliasing views, taken once
        return ws

    return _per_thread("scratch", n, make)


def _load_tridiagonal(diag, off) -> tuple[dict, int]:
    init()
    d = np.asarray(diag, dtype=np.float64)
    n = int(d.size)
    ws = _scratch(n)
    v = ws["np"]
    v["d"][:] = d
    v["e"][:] = 0.0
    if n > 1:
        v["e"][: n - 1] = off
    return ws, n


def thomas_solve(diag, off, rhs) -> np.ndarray | None:
    """Compiled twin of drod.der.tridiag.thomas_solve: x of (diag (N,), off (N-1,)) x = rhs, or None
    on a zero pivot or a non-finite x."""
    ws, n = _load_tridiagonal(diag, off)
    ws["np"]["b"][:] = rhs
    wp.launch(K.tri_solve_kernel, dim=1, inputs=[ws["d"], ws["e"], ws["b"], n, ws["cp"], ws["x"], ws["out"]], device=DEVICE)
    return None if ws["np"]["out"][0] < 0.0 else ws["np"]["x"].copy()


def min_eigenvalue(diag, off, *, rtol: float = 0.0) -> float:
    """Compiled twin of drod.der.tridiag.min_eigenvalue."""
    ws, n = _load_tridiagonal(diag, off)
    wp.launch(K.tri_eig_kernel, dim=1, inputs=[ws["d"], ws["e"], n, float(rtol), ws["out"], ws["inertia"]], device=DEVICE)
    return float(ws["np"]["out"][0])


def inertia(diag, off) -> int:
    """Compiled twin of drod.der.tridiag.inertia (eigenvalues <= 0)."""
    ws, n = _load_tridiagonal(diag, off)
    wp.launch(K.tri_eig_kernel, dim=1, inputs=[ws["d"], ws["e"], n, 1.0, ws["out"], ws["inertia"]], device=DEVICE)
    return int(ws["np"]["inertia"][0])
