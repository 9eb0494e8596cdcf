"""Second-order forward-mode differentiation on numpy arrays ("jets"): exact gradients and Hessians
of the rod's local energy terms, vectorised over stencils.

A :class:`Jet` holds, for M stencils at once, a value (M,), its gradient (M, V) and its Hessian
(M, V, V) with respect to V local variables. Arithmetic and the few elementary functions the 3D rod
needs (sqrt, sin, cos, atan, asin, power series) propagate all three by the chain rule, so the rod's
energy is written once, as plain formulas, and its derivatives are exact to round-off (not finite
differences). The tests hold the result against finite differences of the energy.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Jet", "variables", "constant", "series", "where"]


class Jet:
    """value (M,), grad (M, V), hess (M, V, V)."""

    __slots__ = ("v", "g", "h")
    # numpy arrays on the left of an operator defer to the Jet's reflected methods (no object arrays)
    __array_ufunc__ = None

    def __init__(self, v, g, h):
        self.v, self.g, self.h = v, g, h

    # -- arithmetic --------------------------------------------------------------------------
    def __add__(self, o):
        if isinstance(o, Jet):
            return Jet(self.v + o.v, self.g + o.g, self.h + o.h)
        return Jet(self.v + o, self.g, self.h)

    __radd__ = __add__

    def __neg__(self):
        return Jet(-self.v, -self.g, -self.h)

    def __sub__(self, o):
        return self + (-o)

    def __rsub__(self, o):
        return (-self) + o

    def __mul__(self, o):
        if isinstance(o, Jet):
            outer = self.g[:, :, None] * o.g[:, None, :]
            return Jet(self.v * o.v,
                       self.v[:, None] * o.g + o.v[:, None] * self.g,
                       self.v[:, None, None] * o.h + o.v[:, None, None] * self.h + outer + outer.transpose(0, 2, 1))
        o = np.asarray(o, dtype=np.float64)
        if o.ndim == 1:
            return Jet(self.v * o, self.g * o[:, None], self.h * o[:, None, None])
        return Jet(self.v * o, self.g * o, self.h * o)

    __rmul__ = __mul__

    def __truediv__(self, o):
        if isinstance(o, Jet):
            return self * o.reciprocal()
        return self * (1.0 / np.asarray(o, dtype=np.float64))

    def __rtruediv__(self, o):
        return self.reciprocal() * o

    def apply(self, f0, f1, f2) -> "Jet":
        """f(self) from the values f0, f1 = f', f2 = f'' at self.v (each (M,))."""
        return Jet(f0, f1[:, None] * self.g,
                   f1[:, None, None] * self.h + f2[:, None, None] * self.g[:, :, None] * self.g[:, None, :])

    def reciprocal(self) -> "Jet":
        x = self.v
        return self.apply(1.0 / x, -1.0 / x**2, 2.0 / x**3)

    def square(self) -> "Jet":
        return self * self

    def sqrt(self) -> "Jet":
        r = np.sqrt(self.v)
        return self.apply(r, 0.5 / r, -0.25 / (r * self.v))

    def sin(self) -> "Jet":
        s, c = np.sin(self.v), np.cos(self.v)
        return self.apply(s, c, -s)

    def cos(self) -> "Jet":
        s, c = np.sin(self.v), np.cos(self.v)
        return self.apply(c, -s, -c)

    def atan(self) -> "Jet":
        x = self.v
        d = 1.0 / (1.0 + x * x)
        return self.apply(np.arctan(x), d, -2.0 * x * d * d)

    def asin(self) -> "Jet":
        x = self.v
        r = 1.0 / np.sqrt(1.0 - x * x)
        return self.apply(np.arcsin(x), r, x * r**3)

    def take(self, mask) -> "Jet":
        return Jet(self.v[mask], self.g[mask], self.h[mask])


def variables(values: np.ndarray) -> list[Jet]:
    """V independent variables from ``values`` (M, V): jet k has gradient e_k and Hessian 0."""
    values = np.asarray(values, dtype=np.float64)
    M, V = values.shape
    out = []
    for k in range(V):
        g = np.zeros((M, V))
        g[:, k] = 1.0
        out.append(Jet(values[:, k].copy(), g, np.zeros((M, V, V))))
    return out


def constant(values: np.ndarray, V: int) -> Jet:
    """A jet with value ``values`` (M,) and zero derivatives in V variables."""
    values = np.asarray(values, dtype=np.float64)
    M = values.shape[0]
    return Jet(values.copy(), np.zeros((M, V)), np.zeros((M, V, V)))


def series(x: Jet, coefficients) -> Jet:
    """sum_k c_k x^k by Horner's rule (exact derivatives of the truncated series)."""
    c = list(coefficients)
    out = constant(np.full(x.v.shape, c[-1]), x.g.shape[1])
    for ck in reversed(c[:-1]):
        out = out * x + ck
    return out


def where(mask: np.ndarray, a: Jet, b: Jet) -> Jet:
    """Elementwise choice between two jets of the same shape."""
    return Jet(np.where(mask, a.v, b.v), np.where(mask[:, None], a.g, b.g),
               np.where(mask[:, None, None], a.h, b.h))
