"""Shooting solver for the hanging-filament BVP (tools only: an independent, deliberately naive method).

    theta'' = alpha (1 - s) cos theta,   theta(0) = 0,   theta'(1) = -2 pi n                (1)

Unknown: the clamp curvature c = theta'(0). ``scipy.integrate.solve_ivp`` (DOP853) integrates (1)
together with its variational equation

    v'' = -alpha (1 - s) sin theta v,   v(0) = 0,  v'(0) = 1,   v = d theta / d c             (2)

so F(c) = theta'(1; c) + 2 pi n and F'(c) = v'(1; c) are available for Newton on c. Where the rod
hangs (sin theta ~ -1), (2) reads v'' ~ alpha (1 - s) v, whose growing WKB solution is
exp(int_0^1 sqrt(alpha (1 - s)) ds) = exp((2/3) sqrt(alpha)): the sensitivity |F'(c)| grows like that,
so the round-off of c alone (~1e-16 |c|) moves theta'(1) by ~1e-16 |c| |F'|, and the integration
error (rtol) is amplified the same way. Once that exceeds O(1) no float64 c can satisfy (1) and Newton
stalls - collocation (drod.reference) solves for all nodes at once and never forms this product.

scipy is a test/tool dependency only (house rules): this module lives in tools/, not in drod/.
"""

from __future__ import annotations

import dataclasses
import math

from scipy.integrate import solve_ivp

__all__ = ["ShootingParams", "ShootingResult", "shoot", "solve_shooting"]


@dataclasses.dataclass(frozen=True)
class ShootingParams:
    """Controls of :func:`solve_shooting` (validated, immutable)."""

    # Integrator tolerances: DOP853 at rtol 1e-12 is close to the float64 floor of an 8th-order
    # method on this smooth problem; a looser rtol only moves the failure point to smaller alpha.
    rtol: float = 1e-12
    atol: float = 1e-12
    # Newton on c stops when |F(c)| <= tol * 2 pi n (relative to the boundary value imposed);
    # 1e-8 is what collocation reaches easily (its residual is ~1e-10 and below).
    tol: float = 1e-8
    max_iter: int = 30
    # 10 halvings = 1e-3 of the Newton step: below that a decrease is indistinguishable from noise
    max_halvings: int = 10

    def __post_init__(self):
        for name in ("rtol", "atol", "tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v < 1):
                raise ValueError(f"{name} must be a number in (0, 1), got {v!r}")
        for name in ("max_iter", "max_halvings"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")


@dataclasses.dataclass(frozen=True)
class ShootingResult:
    """Outcome of Newton shooting: status "converged" | "max_iterations" | "stalled"
    | "integration_failed" | "singular". ``c`` = final clamp curvature theta'(0) [1/L], ``residual`` = |theta'(1) + 2 pi n|
    [1/L] at c, ``sensitivity`` = |d theta'(1) / d c| at c (dimensionless), ``iterations`` Newton
    steps, ``history`` the residual after each step."""

    status: str
    c: float
    residual: float
    sensitivity: float
    iterations: int
    history: tuple
    message: str

    @property
    def converged(self) -> bool:
        return self.status == "converged"


def _rhs(alpha):
    def f(s, y):
        th, u, v, w = y
        w1 = alpha * (1.0 - s)
        return [u, w1 * math.cos(th), w, -w1 * math.sin(th) * v]

    return f


def shoot(n: float, alpha: float, c: float, *, params: ShootingParams | None = None):
    """Integrate (1)-(2) from s = 0 with theta'(0) = c. Returns (F, F', ok): F = theta'(1) + 2 pi n,
    F' = d F / d c = v'(1), ok = integration succeeded with finite values."""
    prm = params if params is not None else ShootingParams()
    sol = solve_ivp(_rhs(float(alpha)), (0.0, 1.0), [0.0, float(c), 0.0, 1.0], method="DOP853",
                    rtol=prm.rtol, atol=prm.atol)
    if not sol.success:
        return math.nan, math.nan, False
    y = sol.y[:, -1]
    F, dF = y[1] + 2.0 * math.pi * n, y[3]
    return float(F), float(dF), bool(math.isfinite(F) and math.isfinite(dF))


def solve_shooting(n: float, alpha: float, c0: float, *, params: ShootingParams | None = None) -> ShootingResult:
    """Newton on the clamp curvature c from ``c0``; never raises on non-convergence."""
    prm = params if params is not None else ShootingParams()
    c = float(c0)
    hist = []
    F, dF, ok = shoot(n, alpha, c, params=prm)
    target = prm.tol * 2.0 * math.pi * n
    for it in range(1, prm.max_iter + 1):
        if not ok:
            return ShootingResult("integration_failed", c, math.nan, math.nan, it - 1, tuple(hist),
                                  "solve_ivp failed or produced non-finite values")
        if abs(F) <= target:
            return ShootingResult("converged", c, abs(F), abs(dF), it - 1, tuple(hist), "converged")
        if dF == 0.0:
            return ShootingResult("singular", c, abs(F), 0.0, it - 1, tuple(hist), "dF/dc = 0")
        c_new = c - F / dF
        # backtracking: shooting residuals are violently nonlinear, so halve the Newton step until
        # |F| decreases; if max_halvings halvings (step / 1000) do not help, |F| sits at its noise
        # floor (integration error x sensitivity) and Newton has stalled
        lam, decreased = 1.0, False
        for _ in range(prm.max_halvings + 1):
            F2, dF2, ok2 = shoot(n, alpha, c + lam * (c_new - c), params=prm)
            if ok2 and abs(F2) < abs(F):
                decreased = True
                break
            lam *= 0.5
        if not decreased:
            return ShootingResult("stalled", c, abs(F), abs(dF), it - 1, tuple(hist),
                                  f"no decrease of |F| = {abs(F):.3g} along the Newton step: noise floor")
        c, F, dF, ok = c + lam * (c_new - c), F2, dF2, ok2
        hist.append(abs(F) if ok else math.nan)
    status = "converged" if ok and abs(F) <= target else "max_iterations"
    return ShootingResult(status, c, abs(F) if ok else math.nan, abs(dF) if ok else math.nan,
                          prm.max_iter, tuple(hist), f"{prm.max_iter} Newton steps, |F| = {abs(F):.3g}")
