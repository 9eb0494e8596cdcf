"""An independent 3D discrete elastic rod (numpy, tests only): the check of drod.reference.out_of_plane.

Discrete elastic rod after Bergou, Wardetzky, Robinson, Audoly & Grinspun, "Discrete elastic rods"
(SIGGRAPH 2008) and Bergou et al., "Discrete viscous threads" (SIGGRAPH 2010, time-parallel
reference frames):

* N edges of length h = 1/N; edge k has a unit tangent t_k and a twist angle tau_k of its material
  frame about t_k, measured from a reference director a_k. Inextensibility by construction: the
  degrees of freedom are per edge (phi_k, beta_k, tau_k), t_k = (cos b cos f, cos b sin f, sin b),
  node positions x_{k+1} = x_k + h t_k, x_0 = 0 (the constraint |e_k| = h parametrised; no stretch
  stiffness to choose).
* Reference frame: time-parallel transport (Bergou 2010) from a base configuration: a_k =
  P_{t0_k -> t_k}(a0_k), P the rotation about t0 x t taking t0 to t (a0_k = the in-plane normal of
  the base state). Material frame m1 = cos tau a + sin tau (t x a), m2 = t x m1.
* Bending at vertex i between edges i-1, i (vertex 0: between the clamp frame (e_x, e_y, e_z) and
  edge 0): the curvature binormal kb_i = psi_i (t_{i-1} x t_i) / |t_{i-1} x t_i| with psi_i the
  turning angle (Bergou's kb has |kb| = 2 tan(psi/2); psi itself is the choice that makes this rod
  reduce, in the plane, exactly to drod.der's planar DER, so the planar DER's equilibrium is an
  equilibrium of this rod; the two differ at O(h^2)). Material curvatures
  omega_i^j = (kb_i . m2_j, -kb_i . m1_j), j in {i-1, i}; natural curvature omega_bar = (kappa0, 0)
  per length (kappa0 = -2 pi n: the rest circle bends about m2 = e_z). Energy

      E_bend = sum_i (K / (2 l_i)) (1/2) sum_j |omega_i^j - l_i omega_bar|^2,
      E_twist = sum_i (C / (2 l_i)) m_i^2,   m_i = tau_i - tau_{i-1} + mref_i,
      E_grav = alpha h sum_k W_k t_k . e_y,  W_k = 1 - (k + 1/2) h (weight hanging below edge k),

  with l_i = h (interior) and l_0 = h/2 (the clamp's ghost-edge cell, as drod.der's (2a)), mref_i
  the reference twist (signed angle from P_{t_{i-1} -> t_i}(a_{i-1}) to a_i about t_i; the clamp
  has tau_{-1} = 0 and a_{-1} = e_y). K = 1, C = 1 / (1 + nu). Free end: no terms at node N.

Derivatives: the energy is a sum of local terms (vertex i: 6 variables of edges i-1, i; edge k:
gravity in 2 variables), each written with complex-safe operations; local gradients by the complex
step (Squire & Trapp 1998, exact to round-off) and local Hessians by a central real difference of
the complex-step gradient (step 1e-5 rad: truncation ~1e-10, round-off ~1e-11 relative), then
assembled. Nothing here imports drod.
"""

from __future__ import annotations

import math

import numpy as np

CSTEP = 1e-30  # complex step: no subtraction, so any tiny step is exact to round-off
FD_STEP = 1e-5  # real central difference of the complex-step gradient, rad


def _dot(a, b):
    return np.sum(a * b, axis=-1)


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _transport(t0, t1, v):
    """Parallel transport of v from unit t0 to unit t1: the rotation about t0 x t1 (complex-safe)."""
    b = _cross(t0, t1)
    c = _dot(t0, t1)
    return c[..., None] * v + _cross(b, v) + b * (_dot(b, v) / (1.0 + c))[..., None]


def _atan_ratio(v):
    """arctan(sqrt(v)) / sqrt(v), analytic in v (series below 1e-3: error < v^5 / 11 ~ 1e-16)."""
    small = np.abs(v) < 1e-3
    vs = np.where(small, 1.0, v)
    r = np.sqrt(vs)
    big = np.arctan(r) / r
    ser = 1.0 - v / 3.0 + v**2 / 5.0 - v**3 / 7.0 + v**4 / 9.0
    return np.where(small, ser, big)


def tangents(phi, beta):
    cb = np.cos(beta)
    return np.stack([cb * np.cos(phi), cb * np.sin(phi), np.sin(beta)], axis=-1)


class Rod3D:
    """The 3D rod about a planar base configuration ``phi0`` (N,) (edge angles in the x-y plane;
    the base reference directors are the in-plane normals). Variables q = (phi, beta, tau) (3N,)
    in blocks of N."""

    def __init__(self, n: float, phi0: np.ndarray, *, poisson: float, alpha: float):
        self.phi0 = np.asarray(phi0, dtype=float)
        self.N = self.phi0.size
        self.h = 1.0 / self.N
        self.kappa0 = -2.0 * math.pi * n
        self.c = 1.0 / (1.0 + poisson)
        self.alpha = float(alpha)
        self.W = 1.0 - (np.arange(self.N) + 0.5) * self.h
        self.t0 = tangents(self.phi0, np.zeros(self.N))
        self.a0 = np.stack([-np.sin(self.phi0), np.cos(self.phi0), np.zeros(self.N)], axis=-1)
        self.l = np.full(self.N, self.h)
        self.l[0] = 0.5 * self.h

    def base(self) -> np.ndarray:
        return np.concatenate([self.phi0, np.zeros(2 * self.N)])

    # --- local terms -------------------------------------------------------------------------
    def _frames(self, phi, beta, tau, k):
        """(t, a, m1, m2) of edges k (index array) at the given variables (same leading shape)."""
        t = tangents(phi, beta)
        a = _transport(self.t0[k], t, self.a0[k])
        ta = _cross(t, a)
        m1 = np.cos(tau)[..., None] * a + np.sin(tau)[..., None] * ta
        m2 = _cross(t, m1)
        return t, a, m1, m2

    def vertex_terms(self, x):
        """Bending + twist energy of vertices 0..N-1; x (..., N, 6) = (phi, beta, tau) of edge
        i-1 then of edge i (for vertex 0 the first three are ignored: the clamp frame)."""
        N = self.N
        k = np.arange(N)
        t1, a1, m11, m21 = self._frames(x[..., 3], x[..., 4], x[..., 5], k)
        km = np.maximum(k - 1, 0)
        t0, a0, m10, m20 = self._frames(x[..., 0], x[..., 1], x[..., 2], km)
        tau0 = x[..., 2]
        # the clamp replaces "edge -1" of vertex 0
        ex = np.array([1.0, 0.0, 0.0])
        ey = np.array([0.0, 1.0, 0.0])
        ez = np.array([0.0, 0.0, 1.0])
        first = (k == 0)
        sel = first[:, None]
        t0 = np.where(sel, ex, t0)
        a0 = np.where(sel, ey, a0)
        m10 = np.where(sel, ey, m10)
        m20 = np.where(sel, ez, m20)
        tau0 = np.where(first, 0.0, tau0)
        S = _cross(t0, t1)
        c = _dot(t0, t1)
        v = _dot(S, S) / (1.0 + c) ** 2
        kb = (2.0 * _atan_ratio(v) / (1.0 + c))[..., None] * S  # |kb| = turning angle psi
        l = self.l
        e = 0.0
        for m1, m2 in ((m10, m20), (m11, m21)):
            w1 = _dot(kb, m2) - l * self.kappa0
            w2 = -_dot(kb, m1)
            e = e + 0.5 * (w1 * w1 + w2 * w2)
        e_bend = e / (2.0 * l)
        # reference twist: angle from the transported a_{i-1} to a_i about t_i
        u = _transport(t0, t1, a0)
        sn = _dot(_cross(u, a1), t1)
        cs = _dot(u, a1)
        mref = np.arctan(sn / cs)
        m = x[..., 5] - tau0 + mref
        e_twist = self.c * m * m / (2.0 * l)
        return e_bend + e_twist

    def edge_terms(self, y):
        """Gravity of edges 0..N-1; y (..., N, 2) = (phi, beta)."""
        return self.alpha * self.h * self.W * np.cos(y[..., 1]) * np.sin(y[..., 0])

    # --- assembly ----------------------------------------------------------------------------
    def _vertex_vars(self, q):
        N = self.N
        phi, beta, tau = q[:N], q[N:2 * N], q[2 * N:]
        prev = lambda z: np.concatenate([[0.0], z[:-1]])  # noqa: E731
        x = np.stack([prev(phi), prev(beta), prev(tau), phi, beta, tau], axis=-1)
        # global index of each local variable (vertex 0's first three: -1, the clamp)
        k = np.arange(N)
        km = k - 1
        idx = np.stack([km, N + km, 2 * N + km, k, N + k, 2 * N + k], axis=-1)
        idx[0, :3] = -1
        return x, idx

    def energy(self, q) -> float:
        x, _ = self._vertex_vars(q)
        N = self.N
        y = np.stack([q[:N], q[N:2 * N]], axis=-1)
        return float(np.sum(self.vertex_terms(x)) + np.sum(self.edge_terms(y)))

    def _local(self, fn, x, hess):
        nv = x.shape[-1]
        g = np.empty(x.shape)
        H = np.empty(x.shape + (nv,)) if hess else None
        for a in range(nv):
            xc = x.astype(complex)
            xc[..., a] += 1j * CSTEP
            g[..., a] = fn(xc).imag / CSTEP
            if hess:
                for b in range(nv):
                    xp = xc.copy()
                    xp[..., b] += FD_STEP
                    xm = xc.copy()
                    xm[..., b] -= FD_STEP
                    H[..., a, b] = (fn(xp).imag - fn(xm).imag) / (2.0 * FD_STEP * CSTEP)
        return g, H

    def gradient(self, q) -> np.ndarray:
        return self._assemble(q, hess=False)[0]

    def hessian(self, q) -> np.ndarray:
        """(3N, 3N) Hessian of the energy at q (symmetrised)."""
        H = self._assemble(q, hess=True)[1]
        return 0.5 * (H + H.T)

    def _assemble(self, q, *, hess):
        N = self.N
        x, idx = self._vertex_vars(q)
        gv, Hv = self._local(self.vertex_terms, x, hess)
        y = np.stack([q[:N], q[N:2 * N]], axis=-1)
        ge, He = self._local(self.edge_terms, y, hess)
        g = np.zeros(3 * N)
        ok = idx >= 0
        np.add.at(g, idx[ok], gv[ok])
        k = np.arange(N)
        eidx = np.stack([k, N + k], axis=-1)
        np.add.at(g, eidx.ravel(), ge.ravel())
        H = None
        if hess:
            H = np.zeros((3 * N, 3 * N))
            ia = np.broadcast_to(idx[:, :, None], Hv.shape)
            ib = np.broadcast_to(idx[:, None, :], Hv.shape)
            okh = (ia >= 0) & (ib >= 0)
            np.add.at(H, (ia[okh], ib[okh]), Hv[okh])
            ea = np.broadcast_to(eidx[:, :, None], He.shape)
            eb = np.broadcast_to(eidx[:, None, :], He.shape)
            np.add.at(H, (ea.ravel(), eb.ravel()), He.ravel())
        return g, H

    # --- the out-of-plane block ----------------------------------------------------------------
    def out_of_plane_block(self, H) -> np.ndarray:
        """The (beta, tau) block (2N, 2N) of a Hessian."""
        N = self.N
        return H[N:, N:]

    def out_of_plane_eigenpairs(self, q=None):
        """Eigenvalues/vectors of the out-of-plane block in the metric sum_k h (beta_k^2 + tau_k^2)
        (the discrete int (p1^2 + p3^2) ds: beta = -p1 the tangent's rotation out of the plane,
        tau = p3 the twist, each constant on its edge)."""
        H = self.hessian(self.base() if q is None else q)
        B = self.out_of_plane_block(H) / self.h
        return np.linalg.eigh(B)
