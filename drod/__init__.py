"""drod: equilibria and snaps of a naturally curved elastic filament hanging under gravity.

A planar, inextensible Kirchhoff rod of unit length, clamped horizontally at s = 0 and free at
s = 1, whose rest shape is a circle wound ``n`` times (rest curvature -2*pi*n). Gravity enters
through the single parameter alpha = rho*g*L**3/K.

Public API (everything else is internal):
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
