"""One time step in plain numpy/scipy against jaxves's jitted JAX step, and its dominant operator work.

1. Operators: the ring kernels (Laplace single and double layer, Stokes single layer) at every
   (node, quadrature point) pair from the classical closed forms in complete elliptic integrals
   (scipy.special), assembled into the three dense matrices on node values as
   jaxves.quadrature.layer_operators assembles them (same quadrature rule and log correction, all
   targets), checked against it; and two dense LU solves of a step's size 3(n+1), on random matrices.
2. The whole step (``NumpyStep``): jaxves.integrate.Stepper's step on its general path (no mirror
   symmetry) for lam = 1, no poration, the resolved field model and SBDF2, in numpy/scipy: geometry
   by spectral differentiation matrices, the operators of 1., the implicit charging solve, the
   Maxwell tractions, the bending force with its exact Jacobian (the chain rule by hand, in forward
   mode: ``Dual``), the tension and divergence matrices, the block Stokes solve, the relabelling test
   and the status checks. Its new state from the state after PREP_STEPS jaxves steps of the dc-beta2
   preset (stress-free nu = 0.9 prolate start, dt = 0.025, field on) must match jaxves's step to
   STEP_TOL; it is then timed against jaxves's step on the general and on the mirror path, and stage
   by stage.

The JAX programs are compiled as jaxves compiles its step (jaxves.compilation.options("optimised"): 512-bit
vectors on a CPU with AVX-512). Single-threaded: OPENBLAS_NUM_THREADS=1, XLA's CPU kernels on one
thread, the process pinned to one core (--no-pin: not pinned); glibc's malloc keeps freed memory
(``MALLOC_KEPT``). Times are medians over interleaved rounds, process CPU time and wall time.

    python benchmarks/numpy_step.py              # n = 16, 32, 64 -> benchmarks/results/numpy_step.md/.json
"""
from __future__ import annotations

import ctypes
import os
import sys

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # before numpy/scipy load OpenBLAS
# one core for the whole process (threads inherit it): even with XLA's Eigen single-threaded, XLA's CPU
# runtime otherwise also works on a second thread, which costs CPU time (--no-pin to compare)
PINNED = None
if "--no-pin" not in sys.argv and hasattr(os, "sched_setaffinity"):
    PINNED = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {PINNED})

# glibc's malloc keeps freed memory for reuse (no trimming of the heap, no mmap for large blocks): without it,
# numpy's large temporaries page-fault on every call (n = 64: ~1600 minor faults and ~2 ms of system time in
# each kernel evaluation of ~6 ms), depending on the heap's history
MALLOC_KEPT = False
try:
    _libc = ctypes.CDLL("libc.so.6")
    MALLOC_KEPT = bool(_libc.mallopt(-3, 1 << 25) and _libc.mallopt(-1, 1 << 30))  # M_MMAP_ and M_TRIM_THRESHOLD
except (OSError, AttributeError):
    pass

import jax  # noqa: E402

from jaxves import runtime  # noqa: E402

runtime.limit_xla_threads()  # single-threaded XLA CPU kernels (before any computation)
jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from typing import NamedTuple  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402
import scipy.special as sp  # noqa: E402

import jaxves  # noqa: E402
from jaxves import compilation, integrate, membrane, presets, quadrature  # noqa: E402
from jaxves import geometry as jaxves_geometry  # noqa: E402
from jaxves.integrate import (RESOLUTION_LIMIT, STATUS_AREA, STATUS_CROSSING, STATUS_NAN, STATUS_OK,  # noqa: E402
                              STATUS_RESOLUTION, STATUS_VOLUME)

HERE = os.path.dirname(os.path.abspath(__file__))
TOL = 1e-11  # max |numpy - jaxves| / max |jaxves| allowed per operator, on the same source geometry
# the same where each side interpolates its own source geometry: one ulp of a source's z next to a pole target
# (z - z0 ~ 1e-7 there) changes that kernel value by ~3e-9 relatively (see the report)
OWN_SOURCES_TOL = 1e-9
OPERATORS = ("laplace_single", "laplace_double", "stokes_single")  # the order of numpy_operators' matrices
STEP_TOL = 1e-9  # max |numpy - jaxves| / max |jaxves| allowed for r, z, phi_m and the tension after the step
RELABEL_TOL = 1e-12  # the same for the relabelled fields (the relabelling alone, forced)
PRESET = "dc-beta2"
DT, LEVEL = 0.025, 1.0
PREP_STEPS = 4  # jaxves steps before the compared one: SBDF1, then SBDF2 at omega = 1 on a charging membrane
STEP_FIELDS = ("r", "z", "phi", "zeta")
M_SERIES = 0.05  # power series in m below this (the closed forms divide by m and m^2)
SERIES_TERMS = 16  # term k ~ m^k sqrt(k): 0.05^16 is far below round-off
M1_CARLSON = 0.05  # El from Carlson's R_D below this m1 (the difference K - E loses digits ~ 1/m1)
W_LO, W_HI = 0.2, 0.5  # log window: 1 for m1 <= W_LO, 0 for m1 >= W_HI


def _series_coefficients():
    """Power-series coefficients in m of the five ring integrals (see ``ring_integrals``).

    With phi = pi - 2 theta, int_0^{2pi} f(cos phi) rho^-p dphi = 4 Q^{-p/2} int_0^{pi/2} f(2s^2 - 1)
    (1 - m s^2)^{-p/2} dtheta (s = sin theta); expand (1 - m s^2)^{-p/2} = sum_k (p/2)_k/k! m^k s^{2k}
    and Wallis' integral int_0^{pi/2} s^{2j} dtheta = (pi/2) (1/2)_j / j!.
    """
    k = np.arange(SERIES_TERMS)
    t = lambda j: sp.poch(0.5, k + j) / sp.factorial(k + j)  # noqa: E731
    binom = {p: sp.poch(0.5 * p, k) / sp.factorial(k) * (0.5 * np.pi) for p in (1, 3)}
    return {"K": binom[1] * t(0),                               # int 1/rho: K
            "C1": binom[1] * (2 * t(1) - t(0)),                 # int cos phi / rho
            "E3": binom[3] * t(0),                              # int 1/rho^3
            "D1": binom[3] * 2 * (t(0) - t(1)),                 # int (1 - cos phi) / rho^3: 1 - cos = 2 - 2 s^2
            "U2": binom[3] * 4 * (t(0) - 2 * t(1) + t(2))}      # int (1 - cos phi)^2 / rho^3


SERIES = _series_coefficients()


def log_window(m1):
    """C-infinity window 1 for m1 <= 0.2, 0 for m1 >= 0.5: f(1 - t) / (f(1 - t) + f(t)), f(x) = exp(-1/x)."""
    t = (m1 - W_LO) / (W_HI - W_LO)
    bump = lambda x: np.where(x > 0, np.exp(-1.0 / np.where(x > 0, x, 1.0)), 0.0)  # noqa: E731
    f0, f1 = bump(1.0 - t), bump(t)
    return f0 / (f0 + f1)


def ring_integrals(r, z, r0, z0):
    """Azimuthal integrals int_0^{2pi} g(phi) rho^-p dphi over a source ring (r, z), target (r0, 0, z0).

    rho^2 = Q (1 - m sin^2 theta), phi = pi - 2 theta, Q = (r + r0)^2 + (z - z0)^2, m = 4 r r0 / Q,
    m1 = 1 - m = P / Q, P = (r - r0)^2 + (z - z0)^2 (Pozrikidis 1992, ch. 2). In units of 4 Q^{-p/2}:
      I10 = int 1/rho              = K
      I11 = int cos phi/rho        = ((2 - m) K - 2 E) / m
      I30 = int 1/rho^3            = E / m1
      D1  = int (1 - cos phi)/rho^3 = 2 (K - E) / m                  (= I30 - I31)
      U2  = int (1 - cos phi)^2/rho^3 = 4 ((1 + m1) E - 2 m1 K) / m^2 (= I30 - 2 I31 + I32)
    D1 and U2 are the combinations the kernels need, simplified by hand so that no 1/m1 terms cancel
    near the target. K = K(m) = ellipkm1(m1), E = ellipe(m). For m < M_SERIES: power series in m.
    Returns (values, logc): logc are the coefficients of (-ln m1), from K = Kr + Kl (-ln m1),
    E = Er + El (-ln m1), Kl = K(m1)/pi, El = (K(m1) - E(m1))/pi (DLMF 19.12.1-2), windowed.
    """
    dz = z - z0
    Q = (r + r0) ** 2 + dz**2
    m1 = ((r - r0) ** 2 + dz**2) / Q
    m = 4.0 * r * r0 / Q
    closed = m >= M_SERIES
    mc = np.where(closed, m, 0.5)
    k, e = sp.ellipkm1(np.where(closed, m1, 0.5)), sp.ellipe(mc)
    m1l = np.minimum(m1, W_HI)  # log coefficients only matter (window > 0) for m1 < W_HI
    kl = sp.ellipk(m1l) / np.pi
    el = kl - sp.ellipe(m1l) / np.pi
    near = m1 < M1_CARLSON  # K - E = m1 R_D(0, 1 - m1, 1) / 3 (DLMF 19.25.1): no cancellation as m1 -> 0
    el[near] = m1[near] * sp.elliprd(0.0, 1.0 - m1[near], 1.0) / (3.0 * np.pi)

    def forms(k, e, m1):
        return {"K": k, "C1": ((2.0 - mc) * k - 2.0 * e) / mc, "E3": e / m1, "D1": 2.0 * (k - e) / mc,
                "U2": 4.0 * ((1.0 + m1) * e - 2.0 * m1 * k) / mc**2}

    value, logc = forms(k, e, m1), forms(kl, el, m1)
    win = log_window(m1)
    far = ~closed
    mf = m[far]
    out_v, out_l = {}, {}
    for name in value:
        p = 1 if name in ("K", "C1") else 3
        v = value[name]
        v[far] = np.polynomial.polynomial.polyval(mf, SERIES[name])
        scale = 4.0 * Q ** (-0.5 * p)
        out_v[name], out_l[name] = scale * v, scale * win * np.where(closed, logc[name], 0.0)
    return out_v, out_l


def ring_kernels(r, z, n_r, n_z, r0, z0):
    """Laplace single, Laplace double and Stokes single ring kernels, each (value, logc).

    Laplace single layer int dphi / (4 pi rho) = I10 / (4 pi); double layer (source normal
    n = n_r e_r(phi) + n_z e_z) -int (xh . n) / (4 pi rho^3) dphi with xh . n = n_r (r - r0) + n_z (z - z0)
    + n_r r0 (1 - cos phi); Stokeslet G_ij = delta_ij / rho + xh_i xh_j / rho^3 between e_a(0) at the
    target and e_b(phi) at the source (Pozrikidis 1992, ch. 2), with xh . e_r(0) = r cos phi - r0,
    xh . e_r(phi) = r - r0 cos phi, e_r(0) . e_r(phi) = cos phi: M_rr = I11 + (r^2 + r0^2) I31
    - r r0 (I30 + I32), M_rz = dz (r I31 - r0 I30), M_zr = dz (r I30 - r0 I31), M_zz = I10 + dz^2 I30,
    written without the cancelling 1/m1 parts as
      M_rr = I11 + (r - r0)^2 I31 - r r0 U2,  M_rz = dz ((r - r0) I30 - r D1),
      M_zr = dz ((r - r0) I30 + r0 D1),       M_zz = I10 + dz^2 I30,   I31 = I30 - D1.
    The Stokes arrays have trailing dims (2, 2) [target component, source component].
    """
    d, dz = r - r0, z - z0
    dn = n_r * d + n_z * dz
    out = []
    for I in ring_integrals(r, z, r0, z0):
        i31 = I["E3"] - I["D1"]
        stokes = np.stack([np.stack([I["C1"] + d * d * i31 - r * r0 * I["U2"], dz * (d * I["E3"] - r * I["D1"])], -1),
                           np.stack([dz * (d * I["E3"] + r0 * I["D1"]), I["K"] + dz * dz * I["E3"]], -1)], -2)
        out.append((I["K"] / (4 * np.pi), -(dn * I["E3"] + n_r * r0 * I["D1"]) / (4 * np.pi), stokes))
    return tuple(zip(*out))


def numpy_sources(q, r_nodes, z_nodes):
    """Geometry at the quadrature points from the node values: (r, z, n_r, n_z, jacobian r s')."""
    r, z = q["to_odd"] @ r_nodes, q["to_even"] @ z_nodes
    dr, dz = q["d_odd"] @ r_nodes, q["d_even"] @ z_nodes
    speed = np.sqrt(dr**2 + dz**2)
    return r, z, -dz / speed, dr / speed, r * speed


def numpy_operators(q, r_nodes, z_nodes, src=None):
    """(S, D, Stokes single) on node values, as jaxves.quadrature.layer_operators assembles them:
    W[i, q] = (w_q value - 2 log_correction[i, q] logc) r s', then W @ to_even (even fields: z, scalars)
    or W @ to_odd (odd fields: r). src: the source geometry (default ``numpy_sources``)."""
    r, z, n_r, n_z, jac = numpy_sources(q, r_nodes, z_nodes) if src is None else src
    ls, ld, st = ring_kernels(r[None, :], z[None, :], n_r[None, :], n_z[None, :], r_nodes[:, None], z_nodes[:, None])
    w, corr = q["weight"][None, :], q["log_correction"]
    S = ((w * ls[0] - 2.0 * corr * ls[1]) * jac) @ q["to_even"]
    D = ((w * ld[0] - 2.0 * corr * ld[1]) * jac) @ q["to_even"]
    W = (w[..., None, None] * st[0] - 2.0 * corr[..., None, None] * st[1]) * jac[None, :, None, None]
    G = np.block([[W[:, :, 0, 0] @ q["to_odd"], W[:, :, 0, 1] @ q["to_even"]],
                  [W[:, :, 1, 0] @ q["to_odd"], W[:, :, 1, 1] @ q["to_even"]]])
    return S, D, G



def quadrature_arrays(rule):
    """The arrays of a jaxves.quadrature.Rule as numpy arrays (the quadrature of both sides)."""
    return {name: np.asarray(getattr(rule, name)) for name in
            ("weight", "to_even", "to_odd", "d_even", "d_odd", "log_correction")}


def lu_solve(a, b):
    """a^-1 b by LAPACK's LU (scipy, no finiteness checks)."""
    return scipy.linalg.lu_solve(scipy.linalg.lu_factor(a, check_finite=False), b, check_finite=False)


class Grid:
    """Spectral calculus on the n + 1 nodes alpha_j = pi j / n: node values are samples of a trigonometric
    series whose 2 pi-periodic extension is odd for r and even for z and the scalar fields."""

    def __init__(self, n):
        self.n, self.k = n, np.arange(n + 1)
        self.alpha = np.pi * self.k / n
        self.pole = np.isin(self.k, (0, n))
        eye, series = np.eye(n + 1), np.where(self.pole, 0.5 / n, 1.0 / n)
        extension = {odd: np.hstack([eye, (-1.0 if odd else 1.0) * eye[:, -2:0:-1]]) for odd in (False, True)}
        # coefficients[odd] @ f: the c_k of f(alpha) = Re sum_k c_k exp(i k alpha) (rfft of the 2n-point extension)
        self.coefficients = {odd: (np.fft.rfft(ext, axis=1) * series).T for odd, ext in extension.items()}
        self.d1 = {odd: self.matrix(self.alpha, odd, 1) for odd in (False, True)}
        self.d2 = {odd: self.matrix(self.alpha, odd, 2) for odd in (False, True)}
        # int_0^pi f d alpha of an odd f (the integrands r s', r^2 z' of area and volume) from its sine modes
        modes = ((-1.0) ** self.k[1:] - 1.0) / (1j * self.k[1:])
        self.odd_weights = np.real(modes @ self.coefficients[True][1:])
        self.odd_weights[self.pole] = 0.0

    def matrix(self, alpha, odd, order=0):
        """M with M @ f = d^order f / d alpha^order of the interpolant of node values f, at the angles alpha."""
        return np.real((np.exp(1j * self.k * alpha[:, None]) * (1j * self.k) ** order) @ self.coefficients[odd])


class Dual:
    """Node values (n+1,) with their derivatives (n+1, m) along m directions: the chain rule by hand, in
    forward mode (exact to round-off). Arithmetic with arrays and Duals, and matrix @ Dual."""

    __array_ufunc__ = None  # ndarray (op) Dual: numpy defers to the Dual's reflected operator

    def __init__(self, value, tangent):
        self.value, self.tangent = value, tangent

    def __add__(self, other):
        if isinstance(other, Dual):
            return Dual(self.value + other.value, self.tangent + other.tangent)
        return Dual(self.value + other, self.tangent)

    __radd__ = __add__

    def __neg__(self):
        return Dual(-self.value, -self.tangent)

    def __sub__(self, other):
        return self + (-other)

    def __rsub__(self, other):
        return -self + other

    def __mul__(self, other):
        if isinstance(other, Dual):
            return Dual(self.value * other.value,
                        self.tangent * other.value[:, None] + self.value[:, None] * other.tangent)
        other = np.asarray(other)
        return Dual(self.value * other, self.tangent * other[..., None])

    __rmul__ = __mul__

    def __truediv__(self, other):
        if isinstance(other, Dual):
            ratio = self.value / other.value
            return Dual(ratio, (self.tangent - ratio[:, None] * other.tangent) / other.value[:, None])
        other = np.asarray(other)
        return Dual(self.value / other, self.tangent / other[..., None])

    def __rtruediv__(self, other):
        ratio = other / self.value
        return Dual(ratio, -(ratio / self.value)[:, None] * self.tangent)

    def __pow__(self, p):
        return Dual(self.value**p, (p * self.value ** (p - 1))[:, None] * self.tangent)

    def __rmatmul__(self, matrix):
        return Dual(matrix @ self.value, matrix @ self.tangent)


def select(mask, a, b):
    """np.where(mask, a, b) over the nodes, for arrays, numbers and Duals."""
    duals = [x for x in (a, b) if isinstance(x, Dual)]
    if not duals:
        return np.where(mask, a, b)
    zero = np.zeros_like(duals[0].tangent)
    a, b = (x if isinstance(x, Dual) else Dual(np.broadcast_to(x, mask.shape), zero) for x in (a, b))
    return Dual(np.where(mask, a.value, b.value), np.where(mask[:, None], a.tangent, b.tangent))


class Geo(NamedTuple):
    """Differential geometry at the nodes (as jaxves.geometry.Geometry)."""

    r: np.ndarray
    speed: np.ndarray
    t_r: np.ndarray
    t_z: np.ndarray
    n_r: np.ndarray
    n_z: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    H: np.ndarray
    K: np.ndarray


def geometry(grid, r, z):
    """Unit tangent (dr, dz)/s', outward normal (-dz, dr)/s', meridional curvature k1, azimuthal k2 = sin psi / r
    (its limit -z''/(s' r') on the axis), H = (k1 + k2)/2, K = k1 k2, of node arrays or Duals."""
    dr, dz = grid.d1[True] @ r, grid.d1[False] @ z
    d2r, d2z = grid.d2[True] @ r, grid.d2[False] @ z
    speed = (dr**2 + dz**2) ** 0.5
    k1 = (dz * d2r - dr * d2z) / speed**3
    k2 = select(grid.pole, -d2z / (speed * select(grid.pole, dr, 1.0)), -dz / (speed * select(grid.pole, 1.0, r)))
    return Geo(r=r, speed=speed, t_r=dr / speed, t_z=dz / speed, n_r=-dz / speed, n_z=dr / speed,
               k1=k1, k2=k2, H=0.5 * (k1 + k2), K=k1 * k2)


def resolution(grid, geo):
    """max over the nodes of max(|k1|, |k2|) ds, ds = s' pi / n (jaxves.integrate.resolution)."""
    return float(np.max(np.maximum(np.abs(geo.k1), np.abs(geo.k2)) * geo.speed * np.pi / grid.n))


def surface_laplacian(grid, f, geo):
    """Lap_s f = f_ss + (r_s / r) f_s, 2 f_ss on the axis, of an axisymmetric scalar (array or Dual)."""
    f_s = (grid.d1[False] @ f) / geo.speed
    f_ss = (grid.d1[True] @ f_s) / geo.speed
    return select(grid.pole, 2.0 * f_ss, f_ss + geo.t_r * f_s / select(grid.pole, 1.0, geo.r))


def membrane_forces(grid, r, z, chi, zeta):
    """Bending force chi [2 Lap_s H + 4 H (H^2 - K)] n and tension force grad_s zeta - 2 H zeta n at a given
    tension, each as (f_r, f_z) (jaxves.membrane.bending_force, tension_force), of node arrays or Duals."""
    geo = geometry(grid, r, z)
    bend = chi * (2.0 * surface_laplacian(grid, geo.H, geo) + 4.0 * geo.H * (geo.H**2 - geo.K))
    pull = -2.0 * geo.H * zeta
    zeta_s = (grid.d1[False] @ zeta) / geo.speed
    return (bend * geo.n_r, bend * geo.n_z), (pull * geo.n_r + zeta_s * geo.t_r, pull * geo.n_z + zeta_s * geo.t_z)


def membrane_force_jacobian(grid, x, chi, zeta):
    """(bending force [f_r; f_z] at x = [r; z], d/dx of bending plus tension force at tension zeta), the Jacobian
    exact by the chain rule along the 2(n+1) coordinate directions (jaxves: forward-mode AD)."""
    n1 = x.size // 2
    eye = np.eye(2 * n1)
    r, z = Dual(x[:n1], eye[:n1]), Dual(x[n1:], eye[n1:])  # dr_i/dx_j = delta_ij, dz_i/dx_j = delta_(i+n+1)j
    (bend_r, bend_z), (pull_r, pull_z) = membrane_forces(grid, r, z, chi, zeta)
    return (np.concatenate([bend_r.value, bend_z.value]),
            np.concatenate([(bend_r + pull_r).tangent, (bend_z + pull_z).tangent]))


def tension_matrix(grid, geo):
    """T (2(n+1), n+1) with [f_r; f_z] = T zeta: the tension force grad_s zeta - 2 H zeta n."""
    d_s = grid.d1[False] / geo.speed[:, None]
    return np.concatenate([np.diag(-2.0 * geo.H * geo.n_r) + geo.t_r[:, None] * d_s,
                           np.diag(-2.0 * geo.H * geo.n_z) + geo.t_z[:, None] * d_s])


def divergence_matrix(grid, geo):
    """Div (n+1, 2(n+1)) of div_s u = t . du/ds + u_r / r (2 du_r/ds on the axis)."""
    along_r = (geo.t_r / geo.speed)[:, None] * grid.d1[True]
    hoop = np.diag(np.where(grid.pole, 0.0, 1.0 / np.where(grid.pole, 1.0, geo.r)))
    hoop[grid.pole] = along_r[grid.pole]
    return np.concatenate([along_r + hoop, (geo.t_z / geo.speed)[:, None] * grid.d1[False]], axis=1)


def uneven_spacing(grid, r, z):
    """max s' / min s' - 1 over the nodes: the spacing unevenness that triggers the relabelling."""
    speed = np.sqrt((grid.d1[True] @ r) ** 2 + (grid.d1[False] @ z) ** 2)
    return float(np.max(speed) / np.min(speed) - 1.0)


def equal_arclength_angles(grid, r, z, newton_steps=8):
    """The angles at which the arclength of the curve is j L / n: Newton on s(alpha), as
    jaxves.geometry.equal_arclength_angles."""
    speed = np.sqrt((grid.d1[True] @ r) ** 2 + (grid.d1[False] @ z) ** 2)
    c, k = grid.coefficients[False] @ speed, grid.k[1:]

    def arclength(a):
        return np.real(c[0]) * a + np.real(((np.exp(1j * k * a[:, None]) - 1.0) / (1j * k)) @ c[1:])

    target = arclength(np.array([np.pi])) * grid.alpha / np.pi
    angles = grid.alpha.copy()
    for _ in range(newton_steps):
        angles = np.clip(angles - (arclength(angles) - target) / (grid.matrix(angles, False) @ speed), 0.0, np.pi)
    angles[[0, -1]] = 0.0, np.pi
    return angles


def relabelled(grid, rows, angles):
    """Rows (r, z, then scalar fields) as their interpolants at ``angles``: r odd (zero on the axis), the rest
    even (jaxves.integrate.relabel_fields)."""
    out = rows @ grid.matrix(angles, False).T
    out[0] = grid.matrix(angles, True) @ rows[0]
    out[0, [0, -1]] = 0.0
    return out


class NumpyStep:
    """jaxves.integrate.Stepper's step (module docstring of jaxves.integrate) in numpy/scipy, on its general path
    for lam = 1, no poration, the resolved field model and SBDF2, no filter. ``step(state, dt, level, lap)``:
    the new state; states are dicts of numpy values keyed as jaxves.integrate.State's fields; ``lap(stage)``
    is called at the end of every stage (``STAGES``)."""

    STAGES = ("geometry", "kernels", "electric solve", "tractions", "bending Jacobian", "Stokes solve",
              "relabel test, status")

    def __init__(self, physics, numerics, rule):
        if not (physics.is_unit_viscosity_ratio() and physics.poration is None and numerics.symmetry == "none"
                and numerics.field_model != "averaged" and numerics.scheme == "sbdf2"
                and numerics.reparametrize and numerics.filter_strength == 0):
            raise ValueError("NumpyStep: lam = 1, no poration, symmetry 'none', resolved field, SBDF2, relabelling "
                             "on and no filter only")
        self.chi, self.beta, self.sigma_r, self.eps_r, self.conductance = (
            float(getattr(physics, name)) for name in ("chi", "beta", "sigma_r", "eps_r", "conductance"))
        self.numerics, self.q, self.grid = numerics, quadrature_arrays(rule), Grid(numerics.n)

    def __call__(self, state, dt, level, lap=lambda stage: None):
        grid, n1 = self.grid, self.grid.n + 1
        dt_prev = float(state["dt_prev"])
        omega = dt / dt_prev if dt_prev > 0 else 0.0  # dt_prev = inf at the first step: SBDF1
        gamma, c_now, c_prev = (1.0 + 2.0 * omega) / (1.0 + omega), 1.0 + omega, omega**2 / (1.0 + omega)
        x_now, x_prev = np.concatenate([state["r"], state["z"]]), np.concatenate([state["r_prev"], state["z_prev"]])
        x_hat = c_now * x_now - c_prev * x_prev
        x_star = (1.0 + omega) * x_now - omega * x_prev  # the frozen (extrapolated) shape
        phi_hat = c_now * state["phi"] - c_prev * state["phi_prev"]
        r_star, z_star = x_star[:n1], x_star[n1:]
        geo = geometry(grid, r_star, z_star)
        sharpness = resolution(grid, geo)
        lap("geometry")
        S, D, G = numpy_operators(self.q, r_star, z_star)
        lap("kernels")
        field_free = level == 0.0 and not np.any(phi_hat)  # discharged membrane, no field: no electric stress
        phi, phi_in, flux = (np.zeros(n1),) * 3 if field_free else self.charge(S, D, geo, z_star, phi_hat, level,
                                                                               gamma, dt)
        lap("electric solve")
        f_electric = self.maxwell_force(geo, phi, phi_in, flux)
        lap("tractions")
        f_bend, jac = membrane_force_jacobian(grid, x_star, self.chi, state["zeta"])
        lap("bending Jacobian")
        force = f_bend + jac @ (x_hat / gamma - x_star) + self.beta * f_electric
        x_new, zeta = self.move(G, geo, jac, force, x_hat, gamma, dt)
        lap("Stokes solve")
        new = self.advance(state, x_new, phi, zeta, dt, sharpness)
        lap("relabel test, status")
        return new

    def charge(self, S, D, geo, z, phi_hat, level, gamma, dt):
        """Step 1: (phi_m, phi_i, q = d phi_e/dn) of the direct electric formulation coupled with the BDF charging
        gamma phi_m - phi_hat = dt (E_n,out - g phi_m), E_n,out = -q: one LU solve of size 3(n+1)."""
        n1 = z.size
        eye, zero = np.eye(n1), np.zeros((n1, n1))
        coupled = np.block([[0.5 * eye + D, -S / self.sigma_r, zero],
                            [0.5 * eye - D, S, -(0.5 * eye - D)],
                            [zero, dt * eye, (gamma + dt * self.conductance) * eye]])
        rhs = np.concatenate([np.zeros(n1), -level * (0.5 * z + S @ geo.n_z - D @ z), phi_hat])
        sol = lu_solve(coupled, rhs)
        return sol[2 * n1:], sol[:n1], sol[n1:2 * n1]

    def maxwell_force(self, geo, phi, phi_in, flux):
        """Step 2: the Maxwell traction tau_n n + tau_t t as [f_r; f_z] (jaxves.electric.fields, traction)."""
        n_out, n_in = -flux, -flux / self.sigma_r
        t_out = -(self.grid.d1[False] @ (phi_in - phi)) / geo.speed
        t_in = -(self.grid.d1[False] @ phi_in) / geo.speed
        tau_n = 0.5 * ((n_out * n_out - t_out * t_out) - self.eps_r * (n_in * n_in - t_in * t_in))
        tau_t = 0.5 * ((n_out * t_out + t_out * n_out) - self.eps_r * (n_in * t_in + t_in * n_in))
        return np.concatenate([tau_n * geo.n_r + tau_t * geo.t_r, tau_n * geo.n_z + tau_t * geo.t_z])

    def move(self, G, geo, jac, force, x_hat, gamma, dt):
        """Step 3: [[I - (dt/gamma) M J, -M T], [Div, 0]] [u; zeta] = [M force; 0], M = G / (8 pi) the mobility
        at lam = 1 (one LU solve of size 3(n+1)); returns (X^{n+1} = (x_hat + dt u) / gamma, zeta)."""
        n1 = self.grid.n + 1
        mob = G / (8.0 * np.pi)
        system = np.block([[np.eye(2 * n1) - (dt / gamma) * mob @ jac, -mob @ tension_matrix(self.grid, geo)],
                           [divergence_matrix(self.grid, geo), np.zeros((n1, n1))]])
        sol = lu_solve(system, np.concatenate([mob @ force, np.zeros(n1)]))
        return (x_hat + dt * sol[:2 * n1]) / gamma, sol[2 * n1:]

    def advance(self, state, x_new, phi, zeta, dt, sharpness):
        """Step 4 and the new state: relabelling to equal arclength where the spacing of X^{n+1} is uneven, the
        status checks, and on a failure the state frozen at the last good step (as Stepper.__call__)."""
        grid, n1 = self.grid, self.grid.n + 1
        r, z = x_new[:n1].copy(), x_new[n1:]
        r[[0, -1]] = 0.0
        new = np.stack([r, z, phi, zeta, np.zeros(n1)])  # r, z, phi_m, tension, ln(N/N0) (no poration)
        old = np.stack([state["r"], state["z"], state["phi"], state["log_pores"]])
        if uneven_spacing(grid, r, z) > self.numerics.reparametrize_threshold:
            angles = equal_arclength_angles(grid, r, z)
            new, old = relabelled(grid, new, angles), relabelled(grid, old, angles)
        status = self.status(state, new)
        running = state["status"] == STATUS_OK and dt > 0
        if running and status == STATUS_OK:
            out = dict(state, r=new[0], z=new[1], phi=new[2], zeta=new[3], log_pores=new[4], r_prev=old[0],
                       z_prev=old[1], phi_prev=old[2], log_pores_prev=old[3], dt_prev=dt, t=state["t"] + dt)
            if sharpness > state["peak_resolution"]:
                out.update(peak_resolution=sharpness, peak_time=state["t"] + dt)
            return out
        return dict(state, status=status, fail_time=state["t"] + dt) if running else dict(state)

    def status(self, state, new):
        """STATUS_* of the new rows (r, z, phi_m, ...) as Stepper._status: non-finite values, area or volume drift
        (a spatial stop where the curvature radius is about the node spacing), nodes crossing the axis."""
        grid, numerics = self.grid, self.numerics
        r, z = new[0], new[1]
        dz = grid.d1[False] @ z
        speed = np.sqrt((grid.d1[True] @ r) ** 2 + dz**2)
        area = 2.0 * np.pi * grid.odd_weights @ (r * speed)
        volume = np.pi * grid.odd_weights @ (-r**2 * dz)
        if not np.all(np.isfinite(new[:3])):
            return STATUS_NAN
        if abs(area / state["area0"] - 1.0) > numerics.max_area_drift:
            status = STATUS_AREA
        elif abs(volume / state["volume0"] - 1.0) > numerics.max_volume_drift:
            status = STATUS_VOLUME
        else:
            return STATUS_CROSSING if np.any(r[1:-1] <= 0.0) else STATUS_OK
        spatial = resolution(grid, geometry(grid, state["r"], state["z"])) > RESOLUTION_LIMIT
        return STATUS_RESOLUTION if spatial else status


def median_times(fns, repeats):
    """{name: {cpu, wall}}: median seconds of each fn() over ``repeats`` rounds; each round calls every fn,
    once untimed (warm caches) and once timed, so that all of them see the same load on a shared machine."""
    times = {name: ([], []) for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            fn()
            c0, w0 = time.process_time(), time.perf_counter()
            fn()
            times[name][0].append(time.process_time() - c0)
            times[name][1].append(time.perf_counter() - w0)
    return {name: dict(cpu=float(np.median(c)), wall=float(np.median(w))) for name, (c, w) in times.items()}


class StageClock:
    """``lap(stage)``: records the process CPU and wall seconds since the previous lap (or the clock's start)."""

    def __init__(self):
        self.laps = {}
        self._last = (time.process_time(), time.perf_counter())

    def lap(self, stage):
        now = (time.process_time(), time.perf_counter())
        self.laps[stage] = (now[0] - self._last[0], now[1] - self._last[1])
        self._last = now


def stage_times(step, args, repeats):
    """{stage: {cpu, wall}}: median seconds of each stage of ``step(*args, lap=...)`` over ``repeats`` timed calls
    (each after an untimed one)."""
    laps = []
    for _ in range(repeats):
        step(*args)
        clock = StageClock()
        step(*args, lap=clock.lap)
        laps.append(clock.laps)
    return {stage: dict(cpu=float(np.median([lap[stage][0] for lap in laps])),
                        wall=float(np.median([lap[stage][1] for lap in laps]))) for stage in NumpyStep.STAGES}


def compiled(fn, *args):
    """(fn compiled for args as jaxves compiles its step, {cpu, wall} seconds of lowering and compiling)."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = jax.jit(fn, compiler_options=compilation.options("optimised")).lower(*args).compile()
    return out, dict(cpu=time.process_time() - c0, wall=time.perf_counter() - w0)


def take_step(stepper, state, dt, level):
    """One jaxves step (the stepper an argument of the program, as in jaxves's stepping programs)."""
    return stepper(state, dt, level)


def as_numpy(state):
    """A jaxves.integrate.State as a dict of numpy values."""
    return {f.name: np.asarray(getattr(state, f.name)) for f in dataclasses.fields(integrate.State)}


def relative_differences(mine, ref, names):
    """{name: {max_abs, max_ref, rel}} of max |mine - ref| per field."""
    out = {}
    for name in names:
        a, b = np.asarray(mine[name], float), np.asarray(ref[name], float)
        diff, scale = float(np.max(np.abs(a - b))), float(np.max(np.abs(b)))
        out[name] = dict(max_abs=diff, max_ref=scale, rel=diff / scale if scale > 0 else diff)
    return out


def operator_agreement(n, q, rule, shape, ref):
    """Agreement of ``numpy_operators`` with jaxves.quadrature.layer_operators: ``ref`` (jaxves's program, its own
    source geometry; fails above OWN_SOURCES_TOL) and the same program given numpy's source geometry (kernels and
    assembly alone; fails above TOL)."""
    r_nodes, z_nodes = np.asarray(shape.r), np.asarray(shape.z)
    src = numpy_sources(q, r_nodes, z_nodes)
    mine = numpy_operators(q, r_nodes, z_nodes, src)
    shared, _ = compiled(lambda s, src: quadrature.layer_operators(rule, s, src), shape,
                         quadrature.Sources(*(jnp.asarray(x) for x in src)))
    on_numpy = shared(shape, quadrature.Sources(*(jnp.asarray(x) for x in src)))
    agree = {}
    for name in ("laplace_single", "laplace_double", "stokes_single"):
        a, b, b2 = mine[OPERATORS.index(name)], np.asarray(getattr(ref, name)), np.asarray(getattr(on_numpy, name))
        diff = np.abs(a - b)
        i, j = np.unravel_index(np.argmax(diff), diff.shape)
        agree[name] = dict(max_abs=float(diff[i, j]), max_entry=float(np.max(np.abs(b))), argmax=[int(i), int(j)],
                           rel=float(diff[i, j] / np.max(np.abs(b))),
                           rel_same_sources=float(np.max(np.abs(a - b2)) / np.max(np.abs(b2))))
        if not (agree[name]["rel"] < OWN_SOURCES_TOL and agree[name]["rel_same_sources"] < TOL):
            raise SystemExit(f"n={n}: numpy {name} differs from jaxves by {agree[name]['rel']:.2e} of the largest "
                             f"entry ({agree[name]['rel_same_sources']:.2e} on the same sources)")
    return agree


def step_agreement(n, grid, np_new, ref_new, mirror_new, relabelled_by_jaxves, new_fields):
    """The numpy step's new state against jaxves's (fails above STEP_TOL or on a different status; a different
    relabelling decision would move the nodes far more), jaxves's mirror path against its general path, and the
    numpy relabelling forced on the new fields against jaxves's (fails above RELABEL_TOL)."""
    ref = as_numpy(ref_new)
    agree = dict(fields=relative_differences(np_new, ref, STEP_FIELDS),
                 other_fields=relative_differences(np_new, ref, ("r_prev", "z_prev", "phi_prev", "t", "dt_prev",
                                                                  "peak_resolution")),
                 mirror_vs_general=relative_differences(as_numpy(mirror_new), ref, STEP_FIELDS),
                 status=[int(np_new["status"]), int(ref["status"])],
                 unevenness=uneven_spacing(grid, ref["r"], ref["z"]), relabelled=bool(relabelled_by_jaxves))
    worst = max(agree["fields"].values(), key=lambda d: d["rel"])["rel"]
    if not worst < STEP_TOL or agree["status"][0] != agree["status"][1]:
        raise SystemExit(f"n={n}: the numpy step differs from jaxves's: {worst:.2e} relative (tolerance {STEP_TOL:g}), "
                         f"status {agree['status']}")
    angles = jaxves_geometry.equal_arclength_angles(jaxves_geometry.Shape(*(jnp.asarray(x) for x in new_fields[:2])))
    jax_rows = np.asarray(integrate.relabel_fields(jnp.asarray(new_fields), angles))
    np_rows = relabelled(grid, new_fields, equal_arclength_angles(grid, new_fields[0], new_fields[1]))
    agree["relabel_forced"] = float(np.max(np.abs(np_rows - jax_rows)) / np.max(np.abs(jax_rows)))
    if not agree["relabel_forced"] < RELABEL_TOL:
        raise SystemExit(f"n={n}: numpy relabelling differs from jaxves's by {agree['relabel_forced']:.2e} relative")
    return agree


def jacobian_agreement(n, grid, chi, state):
    """max |J_numpy - J_jaxves| / max |J_jaxves| of d/dx (bending + tension force) at the state's shape and tension,
    J_jaxves by jax.jacfwd of jaxves.membrane.membrane_force_flat; fails above STEP_TOL."""
    x, zeta = np.concatenate([state["r"], state["z"]]), state["zeta"]
    ref = np.asarray(jax.jit(jax.jacfwd(lambda x: membrane.membrane_force_flat(x, chi, jnp.asarray(zeta))))(x))
    rel = float(np.max(np.abs(membrane_force_jacobian(grid, x, chi, zeta)[1] - ref)) / np.max(np.abs(ref)))
    if not rel < STEP_TOL:
        raise SystemExit(f"n={n}: the numpy Jacobian differs from jaxves's by {rel:.2e} relative")
    return dict(rel=rel, max_entry=float(np.max(np.abs(ref))))


def operator_case(n, rule, shape):
    """The operator-level comparison at resolution n: (functions to time, agreement and compile results)."""
    q = quadrature_arrays(rule)
    r_nodes, z_nodes = np.asarray(shape.r), np.asarray(shape.z)
    ops, kernels_compile = compiled(lambda s: quadrature.layer_operators(rule, s), shape)
    size = 3 * (n + 1)  # electric (implicit charging) and tension-constrained Stokes systems
    rng = np.random.default_rng(n)
    systems = [(np.eye(size) + rng.standard_normal((size, size)) / (3.0 * np.sqrt(size)), rng.standard_normal(size))
               for _ in range(2)]

    def np_solves():
        return [lu_solve(a, b) for a, b in systems]

    jsys = [tuple(jnp.asarray(x) for x in ab) for ab in systems]
    solves, _ = compiled(lambda s: [jnp.linalg.solve(a, b) for a, b in s], jsys)
    fns = {"numpy kernels": lambda: numpy_operators(q, r_nodes, z_nodes),
           "jax kernels": lambda: jax.block_until_ready(ops(shape)),
           "numpy solves": np_solves,
           "jax solves": lambda: jax.block_until_ready(solves(jsys))}
    return fns, dict(pairs=int((n + 1) * rule.alpha.size), quadrature_points=int(rule.alpha.size), system_size=size,
                     agreement=operator_agreement(n, q, rule, shape, ops(shape)), kernels_compile_s=kernels_compile,
                     solve_max_difference=max(float(np.max(np.abs(np.asarray(x) - y)))
                                              for x, y in zip(solves(jsys), np_solves())))


def step_case(n, rule, shape):
    """The whole-step comparison at resolution n: (functions to time, the numpy step and its arguments, agreement and
    compile results). The input: the state after PREP_STEPS jaxves steps from ``shape``."""
    physics = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), presets.get(PRESET).make_physics())
    numerics = {sym: jaxves.Numerics(n=n, dt=DT, symmetry=sym) for sym in ("none", "mirror")}
    steppers = {sym: integrate.make_step(physics, numerics[sym], rule) for sym in numerics}
    dt, level = jnp.asarray(DT), jnp.asarray(LEVEL)
    state = integrate.initial_state(shape)
    programs, step_compile = {}, {}
    for sym, stepper in steppers.items():
        programs[sym], step_compile[sym] = compiled(take_step, stepper, state, dt, level)
    for _ in range(PREP_STEPS):
        state = programs["none"](steppers["none"], state, dt, level)[0]
    ref_new, ref_fields = programs["none"](steppers["none"], state, dt, level)
    mirror_new = programs["mirror"](steppers["mirror"], state, dt, level)[0]
    np_step, np_state = NumpyStep(physics, numerics["none"], rule), as_numpy(state)
    np_new = np_step(np_state, DT, LEVEL)
    new_fields = np.stack([np_new[name] for name in STEP_FIELDS])
    agree = step_agreement(n, np_step.grid, np_new, ref_new, mirror_new, ref_fields.relabelled, new_fields)
    agree.update(omega=DT / float(np_state["dt_prev"]),
                 jacobian=jacobian_agreement(n, np_step.grid, np_step.chi, np_state))

    def jax_step(sym):
        return lambda: jax.block_until_ready(programs[sym](steppers[sym], state, dt, level))

    def np_relabelling():
        return relabelled(np_step.grid, new_fields, equal_arclength_angles(np_step.grid, new_fields[0], new_fields[1]))

    fns = {"numpy step": lambda: np_step(np_state, DT, LEVEL), "jax general step": jax_step("none"),
           "jax mirror step": jax_step("mirror"), "numpy relabelling": np_relabelling}
    return fns, (np_step, (np_state, DT, LEVEL)), dict(step_agreement=agree, step_compile_s=step_compile["none"],
                                                         mirror_step_compile_s=step_compile["mirror"])


def measure(n, repeats):
    """Agreement and timings at resolution n (the operator-level and whole-step functions timed in the same rounds)."""
    rule = quadrature.rule(n)
    shape = jaxves.stress_free_shape(0.9, "prolate", n=n)
    operator_fns, results = operator_case(n, rule, shape)
    step_fns, (np_step, args), step_results = step_case(n, rule, shape)
    results.update(step_results)
    times = median_times({**operator_fns, **step_fns}, repeats)
    for key, t in times.items():
        print(f"n={n:3d} {key:<18} {1e3 * t['cpu']:8.3f} ms CPU {1e3 * t['wall']:8.3f} ms wall", flush=True)
    return dict(results, stages=stage_times(np_step, args, repeats), **times)


def ms(r, key, kind="cpu"):
    """Milliseconds of the timed function ``key`` in one n's results."""
    return 1e3 * r[key][kind]


def report_header(results, command, stamp):
    """Title, set-up and method (markdown lines)."""
    return [f"# One time step: numpy/scipy against jaxves's jitted JAX ({stamp})", "",
            f"Command: `{command}` on {platform.node()} ({os.cpu_count()} cores, "
            f"{platform.processor() or platform.machine()}), jax {jax.__version__}, numpy {np.__version__}, "
            f"scipy {scipy.__version__}, CPU backend, float64, OPENBLAS_NUM_THREADS=1, "
            f"XLA_FLAGS='{os.environ.get('XLA_FLAGS', '')}', "
            + (f"process pinned to core {PINNED} (os.sched_setaffinity; --no-pin: not)." if PINNED is not None
               else "process not pinned to one core (XLA's runtime may use a second thread).")
            + " Every JAX program is compiled as jaxves compiles its step: jax.jit with compiler_options = "
            f"jaxves.compilation.options('optimised') = {compilation.options('optimised')} on this CPU. "
            + ("glibc's malloc keeps freed memory (mallopt: no heap trimming, no mmap below 32 MiB), so that numpy's "
               "large temporaries do not page-fault on every call (without it ~1600 minor faults and ~2 ms of "
               "system time per kernel evaluation at n = 64, varying with the heap's history)."
               if MALLOC_KEPT else "glibc's mallopt not available: malloc as the system sets it."), "",
            "Median of repeated rounds (each round calls every timed function twice, timing the second call, so "
            "that numpy and JAX see the same load on this shared machine), process CPU time (wall time in the "
            "second table of each section); ratio = numpy / jax. The JAX times are one call of a compiled program "
            "each, its dispatch included (jaxves runs its steps in chunks of a lax.scan)."]


def step_section(results):
    """The whole step: times, agreement and the numpy step's stages (markdown lines)."""
    first = next(iter(results.values()))
    relabels = "" if any(r["step_agreement"]["relabelled"] for r in results.values()) else ": not in these steps"
    lines = ["", "## The whole step", "",
             "**numpy step**: `NumpyStep`, jaxves.integrate.Stepper's step in numpy/scipy on the general path (no "
             f"mirror symmetry), lam = 1, no poration, resolved field, SBDF2, field on (level {LEVEL}), dt = {DT}: "
             "extrapolation and spectral geometry (differentiation matrices from numpy's FFT), the ring kernels and "
             "the three dense operators of the section below, the electric system coupled with the implicit "
             "charging (scipy LU, 3(n+1)), the Maxwell tractions, the bending force and the Jacobian of bending "
             "plus tension force, the tension and divergence matrices, the tension-constrained Stokes system "
             "(scipy LU, 3(n+1)), the relabelling test (spacing unevenness), the area, volume, axis-crossing and "
             "finiteness checks, and the new state. **The Jacobian** is analytic: the chain rule in forward mode, "
             "by hand (`Dual`: every node field carries its derivatives along all 2(n+1) coordinate directions), "
             "exact to round-off like jaxves's forward-mode AD ('Jacobian' below: against jax.jacfwd at the input "
             "state). **jaxves general / mirror**: jaxves.integrate.make_step(physics, Numerics(n, "
             f"dt={DT}, symmetry='none' / 'mirror')), jitted, the stepper an argument of the program as in jaxves's "
             "stepping programs; the mirror path is what jaxves takes for these symmetric cases (symmetry 'auto'). "
             f"Input of all three: the jaxves state after {PREP_STEPS} steps of the {PRESET} preset from the "
             "stress-free nu = 0.9 prolate shape (SBDF1, then SBDF2; the compared step has omega = "
             f"{first['step_agreement']['omega']:g}, a charging membrane)."]
    header = ("| n | numpy step (ms) | jaxves general (ms) | ratio | jaxves mirror (ms) | ratio "
              "| jaxves general / mirror |")
    for kind in ("cpu", "wall"):
        lines += ["", f"{'Process CPU' if kind == 'cpu' else 'Wall'} time:", "", header, "|---" * 7 + "|"]
        for n, r in results.items():
            num, gen, mir = (ms(r, k, kind) for k in ("numpy step", "jax general step", "jax mirror step"))
            lines.append(f"| {n} | {num:.3f} | {gen:.3f} | {num / gen:.2f} | {mir:.3f} | {num / mir:.2f} "
                         f"| {gen / mir:.2f} |")
    lines += ["", "Agreement of the new state: max |numpy - jaxves general| of r, z, phi_m and the tension zeta, and "
              f"in brackets that over max |jaxves| (required < {STEP_TOL:g}); the status codes agree; 'other': the "
              "largest relative difference of r_prev, z_prev, phi_prev, t, dt_prev and peak_resolution; 'mirror vs "
              "general': jaxves's two paths against each other, the largest relative difference of the four fields; "
              "'Jacobian': max |J_numpy - J_jaxves| / max |J_jaxves|. Relabelling: the spacing unevenness max/min "
              f"s' - 1 of the new shape (the step relabels above {jaxves.Numerics().reparametrize_threshold}"
              f"{relabels}); 'forced relabelling': the numpy relabelling (equal-arclength Newton angles, spectral "
              "interpolation) of the numpy step's new fields against jaxves's equal_arclength_angles + "
              f"relabel_fields, relative (required < {RELABEL_TOL:g}).", "",
              f"Why {STEP_TOL:g}: both sides do the same arithmetic in different orders, and the operators' pole rows "
              "amplify round-off in the interpolated source geometry (the operator agreement below: up to ~5e-11 of "
              "D's largest entry where each side interpolates its own sources); that reaches phi_m through the "
              "electric solve (phi_m is still small after these steps, so relative to its maximum it shows most). "
              "jaxves's own mirror and general paths differ by as much or more. The tolerance sits above these "
              "round-off figures with a margin, and far below what a wrong term or an inexact Jacobian would give.", "",
              "| n | r | z | phi_m | zeta | other | mirror vs general | Jacobian | unevenness | relabelled "
              "| forced relabelling |", "|---" * 11 + "|"]
    for n, r in results.items():
        a = r["step_agreement"]
        cells = [f"{a['fields'][k]['max_abs']:.1e} ({a['fields'][k]['rel']:.1e})" for k in STEP_FIELDS]
        other = max(d["rel"] for d in a["other_fields"].values())
        mirror = max(d["rel"] for d in a["mirror_vs_general"].values())
        lines.append(f"| {n} | " + " | ".join(cells) + f" | {other:.1e} | {mirror:.1e} | {a['jacobian']['rel']:.1e} "
                     f"| {a['unevenness']:.4f} | {'yes' if a['relabelled'] else 'no'} | {a['relabel_forced']:.1e} |")
    return lines + stage_table(results)


def stage_table(results):
    """The numpy step's time by stage, with jaxves's kernels and the rest of its step (markdown lines)."""
    def stage_sum(r, skip=()):
        return 1e3 * sum(t["cpu"] for stage, t in r["stages"].items() if stage not in skip)

    lines = ["", "The numpy step by stage: median CPU ms of each stage over instrumented calls, and its share of their "
             "sum. Below: 'numpy relabelling', the equal-arclength relabelling that the step runs only where the "
             "spacing is uneven (timed alone, forced on the new fields; whether these steps ran it: 'relabelled' "
             "above); for comparison, jaxves's jitted layer_operators ('jax kernels' of the section below) and the "
             "rest of its general step (its whole step minus those), against numpy's kernels stage and the rest of "
             "its stages.", "",
             "| stage | " + " | ".join(f"n={n} (ms) | share" for n in results) + " |",
             "|---" * (1 + 2 * len(results)) + "|"]
    for stage in NumpyStep.STAGES:
        lines.append(f"| {stage} | " + " | ".join(
            f"{1e3 * r['stages'][stage]['cpu']:.3f} | {100 * 1e3 * r['stages'][stage]['cpu'] / stage_sum(r):.0f} %"
            for r in results.values()) + " |")
    rows = (("sum of the stages", stage_sum),
            ("numpy step, uninstrumented", lambda r: ms(r, "numpy step")),
            ("numpy relabelling (where needed)", lambda r: ms(r, "numpy relabelling")),
            ("numpy: the stages other than kernels", lambda r: stage_sum(r, ("kernels",))),
            ("jaxves: kernels (jit(layer_operators))", lambda r: ms(r, "jax kernels")),
            ("jaxves: the rest of its general step", lambda r: ms(r, "jax general step") - ms(r, "jax kernels")))
    for name, value in rows:
        lines.append(f"| {name} | " + " | ".join(f"{value(r):.3f} | " for r in results.values()) + " |")
    return lines


def operator_section(results):
    """The operator-level comparison: times, compile, agreement (markdown lines)."""
    lines = ["", "## One step's operator work", "",
             "**What the numpy side covers**: the ring kernels (Laplace S, D, Stokes single layer) at every "
             "(node, quadrature point) pair from the closed forms in scipy.special.ellipkm1/ellipk/ellipe "
             "(power series in m for m < 0.05), their assembly into the three dense matrices on node values "
             "(the quadrature rule and log correction of jaxves.quadrature.rule(n), full targets, no mirror), and "
             "the step's two dense solves of size 3(n+1) (scipy.linalg.lu_factor + lu_solve, check_finite=False, "
             "on random well-conditioned matrices I + N(0,1)/(3 sqrt(size)) of that size), on the stress-free "
             "nu = 0.9 prolate shape. The JAX side is the same work: jit(layer_operators) and jit of two "
             "jnp.linalg.solve; the last column is jaxves's whole general step of the section above."]
    header = ("| n | pairs | numpy kernels (ms) | jax kernels (ms) | ratio | numpy solves (ms) | jax solves (ms) | ratio "
              "| numpy sum (ms) | jax sum (ms) | ratio | jaxves full step (ms) |")
    for kind in ("cpu", "wall"):
        lines += ["", f"{'Process CPU' if kind == 'cpu' else 'Wall'} time:", "", header, "|---" * 12 + "|"]
        for n, r in results.items():
            nk, jk, ns, js = (ms(r, k, kind) for k in ("numpy kernels", "jax kernels", "numpy solves", "jax solves"))
            lines.append(f"| {n} | {r['pairs']} | {nk:.3f} | {jk:.3f} | {nk / jk:.2f} | {ns:.3f} | {js:.3f} | "
                         f"{ns / js:.2f} | {nk + ns:.3f} | {jk + js:.3f} | {(nk + ns) / (jk + js):.2f} | "
                         f"{ms(r, 'jax general step', kind):.3f} |")
    lines += ["", "Compile (CPU s / wall s, once per n, not in the times above):", "",
              "| n | jit(layer_operators) | jaxves general step | jaxves mirror step |", "|---|---|---|---|"]
    for n, r in results.items():
        c, s, m = r["kernels_compile_s"], r["step_compile_s"], r["mirror_step_compile_s"]
        lines.append(f"| {n} | {c['cpu']:.2f} / {c['wall']:.2f} | {s['cpu']:.2f} / {s['wall']:.2f} "
                     f"| {m['cpu']:.2f} / {m['wall']:.2f} |")
    lines += ["", "Agreement with jaxves.quadrature.layer_operators (float64, compiled as above): max |numpy - jaxves| "
              "/ max |jaxves| per matrix, each side interpolating its own source geometry from the nodes (required < "
              f"{OWN_SOURCES_TOL:g}), with the (row, column) of the largest difference; 'same sources': jaxves's "
              "layer_operators given numpy's source geometry (quadrature.Sources), i.e. the kernels and assembly "
              f"alone (required < {TOL:g}). The difference between the two is round-off in the interpolated source "
              "geometry (numpy's and XLA's matrix products sum in different orders, one ulp apart; more so with "
              "XLA's 512-bit vectors), amplified where a quadrature point lies close to a target. At a pole target "
              "(row 0 or n) the nearest source ring lies only ~1e-8-1e-7 from the pole in z (the pole panels are "
              "graded), so one ulp of its interpolated z (~2e-16 |z|) changes z - z0, and the double layer's "
              "n . (x - x0), by ~1e-9 relatively; with the same sources the matrices agree to round-off. "
              "Solves: max |x_numpy - x_jax|.", "",
              "| n | Laplace S | Laplace D | Stokes single | same sources (S, D, Stokes) "
              "| largest entries (S, D, Stokes) | solves |", "|---|---|---|---|---|---|---|"]
    for n, r in results.items():
        a = r["agreement"]
        lines.append(f"| {n} | " + " | ".join(f"{a[k]['rel']:.1e} at {tuple(a[k]['argmax'])}" for k in OPERATORS)
                     + " | " + ", ".join(f"{a[k]['rel_same_sources']:.1e}" for k in OPERATORS) + " | "
                     + ", ".join(f"{a[k]['max_entry']:.3g}" for k in OPERATORS)
                     + f" | {r['solve_max_difference']:.1e} |")
    return lines


def report(results, command, stamp):
    """The results (markdown lines)."""
    return report_header(results, command, stamp) + step_section(results) + operator_section(results)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[16, 32, 64])
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--out", default=os.path.join(HERE, "results", "numpy_step"))
    parser.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    args = parser.parse_args(argv)
    results = {n: measure(n, args.repeats) for n in args.n}
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    command = ("python benchmarks/numpy_step.py " + " ".join(sys.argv[1:] if argv is None else argv)).strip()
    lines = report(results, command, stamp)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(args.out + ".json", "w") as f:
        json.dump(dict(date=stamp, command=command, machine=platform.node(), cores=os.cpu_count(), pinned_core=PINNED,
                       jax=jax.__version__, numpy=np.__version__, scipy=scipy.__version__,
                       compiler_options=compilation.options("optimised"),
                       results={str(n): r for n, r in results.items()}), f, indent=1)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
