"""Axisymmetric ring kernels (Laplace and Stokes) by azimuthal integration.

Source ring (r, z) with meridian normal (n_r, n_z); target x0 = (r0, 0, z0).
With u = 1 - cos(phi), rho^2 = |x - x0|^2 = P + b u, where
P = (r - r0)^2 + (z - z0)^2, Q = (r + r0)^2 + (z - z0)^2, b = 2 r r0,
m = 4 r r0 / Q, m1 = P / Q.  Every kernel is a combination of

    U(n, p) = int_0^{2 pi} u^n rho^{-p} dphi,   n <= 3, p in {1, 3, 5},

(no r ds Jacobian; the caller multiplies by r ds).  The basis u^n (rather
than cos^n) keeps the near-singular cancellation out of the arithmetic: the
geometric factors (r - r0, z - z0, n . (x - x0)) are formed directly, and each
U(n, p) is a positive integral.  With phi = pi - 2 theta,
u = 2 cos^2 theta and rho^2 = Q (1 - m sin^2 theta), so for m > 1/2
U(n, p) = 4 Q^{-p/2} (2/m)^n sum_k C(n,k) (-m1)^{n-k} L_{k-p/2}, where
L_q = int_0^{pi/2} (1 - m sin^2)^q dtheta obeys
2(q+1) L_{q+1} = (1+2q)(1+m1) L_q - 2q m1 L_{q-1}, L_{-1/2} = K, L_{1/2} = E.
For m <= 1/2, U(n, p) = 4 2^n Q^{-p/2} J_{n,p}(m) with
J_{n,p}(m) = int_0^{pi/2} cos^{2n} theta (1 - m sin^2 theta)^{-p/2} dtheta, analytic
for m < 1: a Chebyshev series in m on [0, 1/2] (degree 22; its terms fall as
5.8^-k), fitted once to the midpoint rule in theta with FIT_POINTS points.

Each kernel returns (value, logc): logc is the coefficient of (-ln m1) in
value (from K = Kr + Kl(-ln m1), E = Er + El(-ln m1)) times a C-infinity
window that is 1 for m1 <= 0.2 and 0 for m1 >= 0.5, so that
value - logc * (-ln m1) is smooth as the source approaches the target.
Coincident points (P = 0) are singular (inf/NaN); the closed form needs
m1 >~ 1e-150 (L_{-5/2} ~ m1^-2 must not overflow).

Source: C. Pozrikidis, Boundary Integral and Singularity Methods for
Linearized Viscous Flow (CUP 1992), ch. 2 (ring kernels); elliptic integrals
in jaxves.elliptic.
"""
import functools
import math

import jax.numpy as jnp
import numpy as np

from jaxves import chebyshev
from jaxves.elliptic import SPLIT_MAX, log_split

__all__ = [
    "single_layer_set",
    "laplace_single",
    "laplace_double",
    "stokes_single",
    "stokes_single_components",
    "stokes_double",
    "stokes_double_components",
    "log_window",
    "M1_SPLIT",
    "FAR_DEGREE",
]

#: closed form (elliptic integrals) for m1 < M1_SPLIT, i.e. m > 1 - M1_SPLIT
M1_SPLIT = SPLIT_MAX
#: Chebyshev degree of the far-pair integrals J_{n,p}(m), 0 <= m <= 1/2 (measured relative error 1.5e-15)
FAR_DEGREE = 22
#: midpoints on [0, pi/2] of the rule the far-pair series are fitted to (the integrand is smooth
#: and periodic: the error falls exponentially with the points, at a rate set by the distance
#: acosh(1/sqrt(m)) >= 0.88 of its singularity from the real axis; round-off long before 200)
FIT_POINTS = 200
_W_LO, _W_HI = 0.2, 0.5  # log window: 1 below _W_LO, 0 above _W_HI


def _far_integral(n: int, p: int, m):
    """J_{n,p}(m) = int_0^{pi/2} cos^{2n} t (1 - m sin^2 t)^{-p/2} dt by the midpoint rule (numpy, m < 1)."""
    theta = (np.arange(FIT_POINTS) + 0.5) * (0.5 * np.pi / FIT_POINTS)
    integrand = np.cos(theta) ** (2 * n) * (1.0 - np.asarray(m)[..., None] * np.sin(theta) ** 2) ** (-0.5 * p)
    return 0.5 * np.pi * np.mean(integrand, axis=-1)


@functools.lru_cache(maxsize=None)
def _far_coefficients(n: int, p: int):
    return chebyshev.fit(lambda m: (_far_integral(n, p, m),), 0.0, 1.0 - M1_SPLIT, FAR_DEGREE)[0]


def _bump(x):
    """exp(-1/x) for x > 0, 0 otherwise (C-infinity, safe gradients)."""
    pos = x > 0
    xs = jnp.where(pos, x, 1.0)
    return jnp.where(pos, jnp.exp(-1.0 / xs), 0.0)


def log_window(m1):
    """C-infinity window: 1 for m1 <= 0.2, 0 for m1 >= 0.5, smooth step between."""
    t = (m1 - _W_LO) / (_W_HI - _W_LO)
    f0 = _bump(1.0 - t)
    f1 = _bump(t)
    return f0 / (f0 + f1)


def _geometry(r, z, r0, z0):
    r, z, r0, z0 = jnp.broadcast_arrays(
        *[jnp.asarray(v, dtype=jnp.result_type(float, v)) for v in (r, z, r0, z0)]
    )
    d = r - r0
    dz = z - z0
    p_ = d * d + dz * dz
    q_ = (r + r0) ** 2 + dz * dz
    return dict(r=r, r0=r0, d=d, dz=dz, P=p_, Q=q_, b=2.0 * r * r0)


def _l_table(k, e, m1, jmin, jmax):
    """L_{j/2} for odd j in [jmin, jmax] from L_{-1/2} = K, L_{1/2} = E.

    2(q+1) L_{q+1} = (1+2q)(1+m1) L_q - 2q m1 L_{q-1}, run downwards for
    q < -1/2 and upwards for q > 1/2 (both stable for 0 < m1 < 1/2).
    """
    tab = {-1: k, 1: e}
    for j in range(-1, jmin, -2):  # q = j/2 -> L_{q-1}
        q = 0.5 * j
        tab[j - 2] = ((1 + 2 * q) * (1 + m1) * tab[j] - 2 * (q + 1) * tab[j + 2]) / (
            2 * q * m1
        )
    for j in range(1, jmax, 2):  # q = j/2 -> L_{q+1}
        q = 0.5 * j
        tab[j + 2] = ((1 + 2 * q) * (1 + m1) * tab[j] - 2 * q * m1 * tab[j - 2]) / (
            2 * (q + 1)
        )
    return tab


def _u_closed(g, needed, cf):
    """Closed-form U(n, p) (elliptic) and log coefficients, valid where cf.

    Outside cf, safe substitute arguments are used (finite values/gradients).
    Returns dict (n, p) -> (value, unwindowed log coefficient).
    """
    Q = g["Q"]
    m1c = jnp.where(cf, g["P"] / Q, 0.25)
    mc = jnp.where(cf, 2.0 * g["b"] / Q, 0.75)
    kr, kl, er, el = log_split(m1c)
    log = -jnp.log(m1c)
    k, e = kr + kl * log, er + el * log
    jmin = min(-p for p in needed)
    jmax = max(2 * n - p for p, n in needed.items())
    # values and log coefficients obey the same linear recurrence (its coefficients are analytic in m1)
    lt_value, lt_log = _l_table(k, e, m1c, jmin, jmax), _l_table(kl, el, m1c, jmin, jmax)
    two_over_m = 2.0 / mc
    qis = 1.0 / jnp.sqrt(Q)
    mpow = [1.0, -m1c, m1c * m1c, -m1c * m1c * m1c]  # (-m1)^j
    out = {}
    for p, nmax in needed.items():
        fac = 4.0 * qis**p
        for n in range(nmax + 1):
            acc = [0.0, 0.0]
            for kk in range(n + 1):
                c = math.comb(n, kk) * mpow[n - kk] if n > kk else 1.0
                acc = [acc[0] + c * lt_value[2 * kk - p], acc[1] + c * lt_log[2 * kk - p]]
            out[(n, p)] = (fac * acc[0], fac * acc[1])
            fac = fac * two_over_m
    return out


def _u_far(g, needed, cf):
    """U(n, p) = 4 2^n Q^{-p/2} J_{n,p}(m) from the Chebyshev series, valid where not cf (m <= 1/2)."""
    m = jnp.where(cf, 0.25, 2.0 * g["b"] / g["Q"])
    qis = 1.0 / jnp.sqrt(g["Q"])
    out = {}
    for p, nmax in needed.items():
        fac = 4.0 * qis**p
        for n in range(nmax + 1):
            out[(n, p)] = fac * (2.0**n) * chebyshev.evaluate(_far_coefficients(n, p), m, 0.0, 1.0 - M1_SPLIT)
    return out


def _u_integrals(g, needed):
    """U(n, p) and their windowed log coefficients.

    needed: dict p -> max n.  Returns dict (n, p) -> (value, logc).
    """
    m1 = g["P"] / g["Q"]
    cf = m1 < M1_SPLIT
    closed = _u_closed(g, needed, cf)
    far = _u_far(g, needed, cf)
    win = log_window(m1)
    return {
        key: (jnp.where(cf, cv, far[key]), win * cl)
        for key, (cv, cl) in closed.items()
    }


def _pint(poly, p, U):
    """int (sum_n poly[n] u^n) rho^{-p} dphi -> (value, logc)."""
    v = 0.0
    lc = 0.0
    for n, c in enumerate(poly):
        uv, ul = U[(n, p)]
        v = v + c * uv
        lc = lc + c * ul
    return v, lc


def _pmul(a, b):
    out = [0.0] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] = out[i + j] + x * y
    return out


def _stack22(rr, rz, zr, zz):
    return jnp.stack([jnp.stack([rr, rz], -1), jnp.stack([zr, zz], -1)], -2)


def _laplace_single(g, U):
    v, lc = U[(0, 1)]
    s = 1.0 / (4.0 * math.pi)
    return s * v, s * lc


def _laplace_double(g, n_r, n_z, U):
    npoly = [n_r * g["d"] + n_z * g["dz"], n_r * g["r0"]]
    v, lc = _pint(npoly, 3, U)
    s = -1.0 / (4.0 * math.pi)
    return s * v, s * lc


def _stokes_single_parts(g, U):
    """The ring Stokeslet's components as ((rr, rz), (zr, zz)) (value, logc) pairs."""
    d, dz, r, r0 = g["d"], g["dz"], g["r"], g["r0"]
    ar = [d, -r]  # xh . e_r(0)  = (r - r0) - r u
    br = [d, r0]  # xh . e_r(phi) = (r - r0) + r0 u
    c_rr = _pint([1.0, -1.0], 1, U)  # e_r(0) . e_r(phi) = 1 - u
    a_rr = _pint(_pmul(ar, br), 3, U)
    a_r = _pint(ar, 3, U)
    b_r = _pint(br, 3, U)
    u01 = U[(0, 1)]
    u03 = U[(0, 3)]
    return ((_pair(lambda i: c_rr[i] + a_rr[i]), _pair(lambda i: dz * a_r[i])),
            (_pair(lambda i: dz * b_r[i]), _pair(lambda i: u01[i] + dz * dz * u03[i])))


def _pair(fn):
    """(value, logc) = (fn(0), fn(1))."""
    return fn(0), fn(1)


def _stacked(parts):
    """(value, logc) with trailing dims (2, 2) from nested component pairs ((rr, rz), (zr, zz))."""
    return tuple(_stack22(*(parts[a][b][i] for a in range(2) for b in range(2))) for i in range(2))


def laplace_single(r, z, r0, z0):
    """int_0^{2pi} dphi / (4 pi rho) = K(m) / (pi sqrt(Q)).  Returns (value, logc)."""
    g = _geometry(r, z, r0, z0)
    return _laplace_single(g, _u_integrals(g, {1: 0}))


def laplace_double(r, z, n_r, n_z, r0, z0):
    """int n(phi) . grad_x [1/(4 pi rho)] dphi = -int (xh . n) / (4 pi rho^3) dphi.

    xh . n = n_r (r - r0) + n_z (z - z0) + n_r r0 u.  Returns (value, logc).
    """
    g = _geometry(r, z, r0, z0)
    return _laplace_double(g, jnp.asarray(n_r), jnp.asarray(n_z), _u_integrals(g, {3: 1}))


def stokes_single(r, z, r0, z0):
    """Ring Stokeslet M_ab = int e_a(0) . G(xh) . e_b(phi) dphi, a, b in {r, z}.

    G_ij = delta_ij / rho + xh_i xh_j / rho^3 (no 1/(8 pi mu) prefactor).
    Returns (M, logc), each with trailing dims (2, 2) indexed [a, b]
    (a: target component, b: source component).
    """
    return _stacked(stokes_single_components(r, z, r0, z0))


def stokes_single_components(r, z, r0, z0):
    """``stokes_single`` as nested component pairs ((rr, rz), (zr, zz)) of (value, logc): separate arrays
    rather than a trailing (2, 2), each written contiguously (the operators' assembly uses them apart)."""
    g = _geometry(r, z, r0, z0)
    return _stokes_single_parts(g, _u_integrals(g, {1: 1, 3: 2}))


def single_layer_set(r, z, n_r, n_z, r0, z0):
    """laplace_single, laplace_double and stokes_single sharing one evaluation of U(n, p).

    Returns three (value, logc) pairs (the time stepper needs all three at the same pairs), the
    Stokeslet's as in ``stokes_single_components``.
    """
    g = _geometry(r, z, r0, z0)
    U = _u_integrals(g, {1: 1, 3: 2})
    return (_laplace_single(g, U), _laplace_double(g, jnp.asarray(n_r), jnp.asarray(n_z), U),
            _stokes_single_parts(g, U))


def stokes_double(r, z, n_r, n_z, r0, z0):
    """Ring stresslet T_ab = int e_a(0)_i T_ijk(xh) e_b(phi)_j n_k(phi) dphi.

    T_ijk = -6 xh_i xh_j xh_k / rho^5, n(phi) = n_r e_r(phi) + n_z e_z.
    Returns (T, logc), each with trailing dims (2, 2) indexed [a, b].
    """
    return _stacked(stokes_double_components(r, z, n_r, n_z, r0, z0))


def stokes_double_components(r, z, n_r, n_z, r0, z0):
    """``stokes_double`` as nested component pairs ((rr, rz), (zr, zz)) of (value, logc)."""
    g = _geometry(r, z, r0, z0)
    n_r, n_z = jnp.asarray(n_r), jnp.asarray(n_z)
    U = _u_integrals(g, {5: 3})
    d, dz, r, r0 = g["d"], g["dz"], g["r"], g["r0"]
    ar = [d, -r]
    br = [d, r0]
    npoly = [n_r * d + n_z * dz, n_r * r0]
    rr = _pint(_pmul(_pmul(ar, br), npoly), 5, U)
    rn = _pint(_pmul(ar, npoly), 5, U)
    bn = _pint(_pmul(br, npoly), 5, U)
    nn = _pint(npoly, 5, U)
    return ((_pair(lambda i: -6.0 * rr[i]), _pair(lambda i: -6.0 * (dz * rn[i]))),
            (_pair(lambda i: -6.0 * (dz * bn[i])), _pair(lambda i: -6.0 * (dz * dz * nn[i]))))
