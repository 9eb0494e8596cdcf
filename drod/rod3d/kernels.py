"""Warp kernels of the 3D rod (float64, CPU): the node terms (2) of drod/rod3d/model.py with their
exact gradients and Hessians in the six local coordinates of each stencil, on second-order jets
(the Warp twin of drod/rod3d/jets.py), one node per thread.

Every ``@wp.func`` here mirrors a numpy function of drod/rod3d/model.py or jets.py operation for
operation (same series, same switch to the closed form of asin at u = 1e-2), so the two agree to
round-off (tests/test_rod3d_kernels.py). Only this module and drod/rod3d/launch.py import Warp.
"""

from __future__ import annotations

import warp as wp

wp.config.quiet = True
# Forward only: no adjoints are needed (the derivatives are the jets'), and generating them would
# triple the compiled code of these heavily inlined functions.
wp.set_module_options({"enable_backward": False})

vec6d = wp.types.vector(length=6, dtype=wp.float64)
mat66d = wp.types.matrix(shape=(6, 6), dtype=wp.float64)


@wp.struct
class Jet:
    v: wp.float64
    g: vec6d
    h: mat66d


@wp.struct
class JQuat:
    w: Jet
    x: Jet
    y: Jet
    z: Jet


# A jet in the three coordinates of one edge. Each edge's local quaternion depends on its own
# (rho1, rho2, theta) only, so its six-variable jets are zero outside one 3 x 3 block: computed on
# three-variable jets (12 numbers instead of 43) and lifted, every nonzero entry comes from the
# same operations in the same order, at about a quarter of the cost.
@wp.struct
class Jet3:
    v: wp.float64
    g: wp.vec3d
    h: wp.mat33d


@wp.struct
class JQuat3:
    w: Jet3
    x: Jet3
    y: Jet3
    z: Jet3


@wp.func
def jconst(x: wp.float64):
    r = Jet()
    r.v = x
    r.g = vec6d()
    r.h = mat66d()
    return r


@wp.func
def jvar(x: wp.float64, k: int):
    r = Jet()
    r.v = x
    r.g = vec6d()
    r.g[k] = wp.float64(1.0)
    r.h = mat66d()
    return r


@wp.func
def jadd(a: Jet, b: Jet):
    r = Jet()
    r.v = a.v + b.v
    r.g = a.g + b.g
    r.h = a.h + b.h
    return r


@wp.func
def jsub(a: Jet, b: Jet):
    r = Jet()
    r.v = a.v - b.v
    r.g = a.g - b.g
    r.h = a.h - b.h
    return r


@wp.func
def jaddc(a: Jet, c: wp.float64):
    r = Jet()
    r.v = a.v + c
    r.g = a.g
    r.h = a.h
    return r


@wp.func
def jscale(a: Jet, s: wp.float64):
    r = Jet()
    r.v = a.v * s
    r.g = a.g * s
    r.h = a.h * s
    return r


@wp.func
def jmul(a: Jet, b: Jet):
    r = Jet()
    r.v = a.v * b.v
    r.g = a.v * b.g + b.v * a.g
    o = wp.outer(a.g, b.g)
    r.h = a.v * b.h + b.v * a.h + o + wp.transpose(o)
    return r


@wp.func
def japply(a: Jet, f0: wp.float64, f1: wp.float64, f2: wp.float64):
    r = Jet()
    r.v = f0
    r.g = f1 * a.g
    r.h = f1 * a.h + f2 * wp.outer(a.g, a.g)
    return r


@wp.func
def jrecip(a: Jet):
    x = a.v
    return japply(a, wp.float64(1.0) / x, -wp.float64(1.0) / (x * x), wp.float64(2.0) / (x * x * x))


@wp.func
def jdiv(a: Jet, b: Jet):
    return jmul(a, jrecip(b))


@wp.func
def jsqrt(a: Jet):
    r = wp.sqrt(a.v)
    return japply(a, r, wp.float64(0.5) / r, -wp.float64(0.25) / (r * a.v))


@wp.func
def jsin(a: Jet):
    s = wp.sin(a.v)
    c = wp.cos(a.v)
    return japply(a, s, c, -s)


@wp.func
def jcos(a: Jet):
    s = wp.sin(a.v)
    c = wp.cos(a.v)
    return japply(a, c, -s, -c)


@wp.func
def jatan(a: Jet):
    x = a.v
    d = wp.float64(1.0) / (wp.float64(1.0) + x * x)
    return japply(a, wp.atan(x), d, -wp.float64(2.0) * x * d * d)


@wp.func
def jasin(a: Jet):
    x = a.v
    r = wp.float64(1.0) / wp.sqrt(wp.float64(1.0) - x * x)
    return japply(a, wp.asin(x), r, x * r * r * r)


@wp.func
def jseries(x: Jet, c: wp.array(dtype=wp.float64), n: int):
    """sum_{k < n} c_k x^k by Horner's rule (jets.series)."""
    out = jconst(c[n - 1])
    for k in range(n - 2, -1, -1):
        out = jaddc(jmul(out, x), c[k])
    return out


@wp.func
def j3var(x: wp.float64, k: int):
    r = Jet3()
    r.v = x
    r.g = wp.vec3d()
    r.g[k] = wp.float64(1.0)
    r.h = wp.mat33d()
    return r


@wp.func
def j3const(x: wp.float64):
    r = Jet3()
    r.v = x
    r.g = wp.vec3d()
    r.h = wp.mat33d()
    return r


@wp.func
def j3add(a: Jet3, b: Jet3):
    r = Jet3()
    r.v = a.v + b.v
    r.g = a.g + b.g
    r.h = a.h + b.h
    return r


@wp.func
def j3sub(a: Jet3, b: Jet3):
    r = Jet3()
    r.v = a.v - b.v
    r.g = a.g - b.g
    r.h = a.h - b.h
    return r


@wp.func
def j3addc(a: Jet3, c: wp.float64):
    r = Jet3()
    r.v = a.v + c
    r.g = a.g
    r.h = a.h
    return r


@wp.func
def j3scale(a: Jet3, s: wp.float64):
    r = Jet3()
    r.v = a.v * s
    r.g = a.g * s
    r.h = a.h * s
    return r


@wp.func
def j3mul(a: Jet3, b: Jet3):
    r = Jet3()
    r.v = a.v * b.v
    r.g = a.v * b.g + b.v * a.g
    o = wp.outer(a.g, b.g)
    r.h = a.v * b.h + b.v * a.h + o + wp.transpose(o)
    return r


@wp.func
def j3apply(a: Jet3, f0: wp.float64, f1: wp.float64, f2: wp.float64):
    r = Jet3()
    r.v = f0
    r.g = f1 * a.g
    r.h = f1 * a.h + f2 * wp.outer(a.g, a.g)
    return r


@wp.func
def j3series(x: Jet3, c: wp.array(dtype=wp.float64), n: int):
    out = j3const(c[n - 1])
    for k in range(n - 2, -1, -1):
        out = j3addc(j3mul(out, x), c[k])
    return out


@wp.func
def lift(a: Jet3, off: int):
    """The six-variable jet of a three-variable one in the coordinates off, off + 1, off + 2."""
    r = Jet()
    r.v = a.v
    r.g = vec6d()
    r.h = mat66d()
    for k in range(3):
        r.g[off + k] = a.g[k]
        for l in range(3):
            r.h[off + k, off + l] = a.h[k, l]
    return r


@wp.func
def jmul_ab(a: Jet3, b: Jet3):
    """jmul(lift(a, 0), lift(b, 3)): the product of a jet in edge A's coordinates and one in edge
    B's. Each entry is the one jmul computes (the others add exact zeros), from blocks: a.v b.h,
    b.v a.h on the diagonal blocks and the outer product of the gradients off them."""
    r = Jet()
    r.v = a.v * b.v
    r.g = vec6d()
    r.h = mat66d()
    for k in range(3):
        r.g[k] = b.v * a.g[k]
        r.g[3 + k] = a.v * b.g[k]
        for l in range(3):
            r.h[k, l] = b.v * a.h[k, l]
            r.h[3 + k, 3 + l] = a.v * b.h[k, l]
            r.h[k, 3 + l] = a.g[k] * b.g[l]
            r.h[3 + l, k] = a.g[k] * b.g[l]
    return r


@wp.func
def local_quaternion3(qa: wp.vec4d, d: wp.vec3d, cos_half: wp.array(dtype=wp.float64),
                      sinc_half: wp.array(dtype=wp.float64), terms: int):
    """q_a (x) exp((r1, r2, 0)/2) (x) exp((0, 0, th)/2) on the jets of (r1, r2, th) = d
    (model._local_quaternion), the exponential's series in r^2 truncated to ``terms`` terms."""
    r1 = j3var(d[0], 0)
    r2 = j3var(d[1], 1)
    th = j3var(d[2], 2)
    rr = j3add(j3mul(r1, r1), j3mul(r2, r2))
    C = j3series(rr, cos_half, terms)
    S = j3series(rr, sinc_half, terms)
    half = j3scale(th, wp.float64(0.5))
    sh = wp.sin(half.v)
    chh = wp.cos(half.v)
    ct = j3apply(half, chh, -sh, -chh)
    st = j3apply(half, sh, chh, -sh)
    pw = j3mul(C, ct)
    px = j3mul(S, j3add(j3mul(r1, ct), j3mul(r2, st)))
    py = j3mul(S, j3sub(j3mul(r2, ct), j3mul(r1, st)))
    pz = j3mul(C, st)
    w = qa[0]
    x = qa[1]
    y = qa[2]
    z = qa[3]
    q = JQuat3()
    q.w = j3sub(j3sub(j3sub(j3scale(pw, w), j3scale(px, x)), j3scale(py, y)), j3scale(pz, z))
    q.x = j3sub(j3add(j3add(j3scale(px, w), j3scale(pw, x)), j3scale(pz, y)), j3scale(py, z))
    q.y = j3add(j3add(j3sub(j3scale(py, w), j3scale(pz, x)), j3scale(pw, y)), j3scale(px, z))
    q.z = j3add(j3sub(j3add(j3scale(pz, w), j3scale(py, x)), j3scale(px, y)), j3scale(pw, z))
    return q


@wp.func
def psi_over_sigma(u: Jet, asin_series: wp.array(dtype=wp.float64), max_u: wp.float64):
    """2 asin(sqrt(u))/sqrt(u) on jets, series below max_u (model._psi_over_sigma)."""
    if u.v < max_u:
        # the series and its first two derivatives in u by Horner's rule on scalars, then one
        # chain rule (model._psi_over_sigma): the same truncated series as jets of u
        n = asin_series.shape[0]
        f0 = asin_series[n - 1]
        f1 = wp.float64(0.0)
        f2 = wp.float64(0.0)
        for k in range(n - 2, -1, -1):
            f2 = f2 * u.v + wp.float64(2.0) * f1
            f1 = f1 * u.v + f0
            f0 = f0 * u.v + asin_series[k]
        return japply(u, wp.float64(2.0) * f0, wp.float64(2.0) * f1, wp.float64(2.0) * f2)
    sq = jsqrt(u)
    return jscale(jdiv(jasin(sq), sq), wp.float64(2.0))


@wp.kernel
def node_terms_kernel(quats: wp.array(dtype=wp.vec4d), dq: wp.array(dtype=wp.vec3d), clamp: wp.vec4d,
                      lengths: wp.array(dtype=wp.float64), weights: wp.array(dtype=wp.float64),
                      kappa0: wp.float64, twist_stiffness: wp.float64, alpha: wp.float64, h: wp.float64,
                      cos_half: wp.array(dtype=wp.float64), sinc_half: wp.array(dtype=wp.float64),
                      asin_series: wp.array(dtype=wp.float64), max_u: wp.float64, terms: int,
                      out_e: wp.array(dtype=wp.float64), out_g: wp.array(dtype=vec6d),
                      out_h: wp.array(dtype=mat66d), out_ga: wp.array(dtype=vec6d)):
    """Node i's term (2) of drod/rod3d/model.py: value, gradient and Hessian in the coordinates
    (rho1, rho2, theta) of edge i-1 (the clamp for i = 0, whose derivatives the host drops) and of
    edge i; ``out_ga`` the gradient of the gravity term per unit alpha. ``terms``: the series
    length of the exponential map (model.CENTRED_TERMS at the chart's centre, dq = 0, where the
    truncated series has the exact value, gradient and Hessian; the full length elsewhere)."""
    i = wp.tid()
    qa = clamp
    da = wp.vec3d()
    if i > 0:
        qa = quats[i - 1]
        da = dq[i - 1]
    qb = quats[i]
    db = dq[i]
    QA = local_quaternion3(qa, da, cos_half, sinc_half, terms)
    QB = local_quaternion3(qb, db, cos_half, sinc_half, terms)
    # Q = conj(QA) (x) QB
    w = jadd(jadd(jadd(jmul_ab(QA.w, QB.w), jmul_ab(QA.x, QB.x)), jmul_ab(QA.y, QB.y)), jmul_ab(QA.z, QB.z))
    x = jadd(jsub(jsub(jmul_ab(QA.w, QB.x), jmul_ab(QA.x, QB.w)), jmul_ab(QA.y, QB.z)), jmul_ab(QA.z, QB.y))
    y = jsub(jsub(jadd(jmul_ab(QA.w, QB.y), jmul_ab(QA.x, QB.z)), jmul_ab(QA.y, QB.w)), jmul_ab(QA.z, QB.x))
    z = jsub(jadd(jsub(jmul_ab(QA.w, QB.z), jmul_ab(QA.x, QB.y)), jmul_ab(QA.y, QB.x)), jmul_ab(QA.z, QB.w))
    if w.v < wp.float64(0.0):
        w = jscale(w, wp.float64(-1.0))
        x = jscale(x, wp.float64(-1.0))
        y = jscale(y, wp.float64(-1.0))
        z = jscale(z, wp.float64(-1.0))
    u = jadd(jmul(x, x), jmul(y, y))
    ps = psi_over_sigma(u, asin_series, max_u)
    psi2 = jmul(jmul(ps, ps), u)
    c = jsqrt(jadd(jmul(w, w), jmul(z, z)))
    kb_b = jdiv(jmul(ps, jsub(jmul(w, y), jmul(z, x))), c)
    kb_a = jdiv(jmul(ps, jadd(jmul(z, x), jmul(w, y))), c)
    m = jscale(jatan(jdiv(z, w)), wp.float64(2.0))
    l = lengths[i]
    bend = jscale(jaddc(jsub(psi2, jscale(jadd(kb_a, kb_b), l * kappa0)), l * l * kappa0 * kappa0),
                  wp.float64(0.5) / l)
    tw = jscale(jmul(m, m), wp.float64(0.5) * twist_stiffness / l)
    # gravity per unit alpha: its gradient is also dg/dalpha, the load direction of the tangent
    grav = lift(j3scale(j3sub(j3mul(QB.y, QB.z), j3mul(QB.w, QB.x)), wp.float64(2.0) * h * weights[i]), 3)
    e = jadd(jadd(bend, tw), jscale(grav, alpha))
    out_e[i] = e.v
    out_g[i] = e.g
    out_h[i] = e.h
    out_ga[i] = grav.g
