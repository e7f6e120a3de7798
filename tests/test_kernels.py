"""Tests for jaxves.kernels (axisymmetric ring kernels).

Reference: brute-force azimuthal quadrature of the 3-D kernels in numpy
(Gauss-Legendre, 48 nodes per panel, panels graded geometrically away from
phi = 0 starting at the peak width sqrt(P / (2 r r0)); spectrally accurate,
checked against scipy.integrate.quad below).

Tolerance: 1e-12 relative to the kernel scale S = int |integrand| dphi.  Any
quadrature or closed-form evaluation has rounding error ~ eps * S (the value
itself can be much smaller than S by cancellation, e.g. a double layer with
xh . n changing sign around the ring), so |err| <= 1e-12 S is the meaningful
"~1e-12 relative" test.  Measured errors are <= 1.6e-15 S.
"""
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import jaxves.kernels as kn
from jaxves.kernels import (
    laplace_double,
    laplace_single,
    log_window,
    stokes_double,
    stokes_single,
)

TOL = 1e-12

# jitted kernels (op-by-op dispatch is slow)
J_LS = jax.jit(laplace_single)
J_LD = jax.jit(laplace_double)
J_SS = jax.jit(stokes_single)
J_SD = jax.jit(stokes_double)
_PAD = 512  # every batched evaluation is padded to this length: one compile per kernel
_PAD_PT = (1.3, 0.4, 0.6, 0.8, 0.5, -0.2)


# ----------------------------------------------------------------- reference
_GX, _GW = np.polynomial.legendre.leggauss(48)


def _nodes(P, b):
    w = math.sqrt(P / b) if b > 0 else math.pi
    edges = [0.0]
    h = min(w, math.pi) / 2
    while edges[-1] + h < math.pi:
        edges.append(edges[-1] + h)
        h *= 1.6
    edges.append(math.pi)
    e = np.array(edges)
    lo, hi = e[:-1, None], e[1:, None]
    return (0.5 * (hi - lo) * _GX + 0.5 * (hi + lo)).ravel(), (0.5 * (hi - lo) * _GW).ravel()


def _integrands(phi, r, z, nr, nz, r0, z0):
    """3-D kernel integrands at azimuths phi: dict name -> (..., M) arrays."""
    c, s = np.cos(phi), np.sin(phi)
    # x - x0 with r cos(phi) - r0 written as (r - r0) - 2 r sin^2(phi/2): no
    # cancellation near phi = 0 for nearly coincident points
    xh = np.stack([(r - r0) - 2 * r * np.sin(0.5 * phi) ** 2, r * s, np.full_like(phi, z - z0)])
    rho = np.sqrt(np.sum(xh * xh, axis=0))
    n = np.stack([nr * c, nr * s, np.full_like(phi, nz)])
    xn = np.sum(xh * n, axis=0)
    one, zero = np.ones_like(phi), np.zeros_like(phi)
    ea = [np.stack([one, zero, zero]), np.stack([zero, zero, one])]  # e_r(0), e_z
    eb = [np.stack([c, s, zero]), ea[1]]  # e_r(phi), e_z
    out = {
        "ls": 1 / (4 * np.pi * rho),
        "ld": -xn / (4 * np.pi * rho**3),
        "ss": np.empty((2, 2) + phi.shape),
        "sd": np.empty((2, 2) + phi.shape),
    }
    for i in range(2):
        for j in range(2):
            xa = np.sum(xh * ea[i], axis=0)
            xb = np.sum(xh * eb[j], axis=0)
            out["ss"][i, j] = np.sum(ea[i] * eb[j], axis=0) / rho + xa * xb / rho**3
            out["sd"][i, j] = -6 * xa * xb * xn / rho**5
    return out


def reference(r, z, nr, nz, r0, z0):
    """(values, scales): brute-force int_0^{2pi} f dphi and int |f| dphi."""
    P = (r - r0) ** 2 + (z - z0) ** 2
    phi, wt = _nodes(P, 2 * r * r0)
    f = _integrands(phi, r, z, nr, nz, r0, z0)
    val = {k: 2 * np.sum(wt * v, axis=-1) for k, v in f.items()}
    sca = {k: 2 * np.sum(wt * np.abs(v), axis=-1) for k, v in f.items()}
    return val, sca


def _m1(r, z, r0, z0):
    return ((r - r0) ** 2 + (z - z0) ** 2) / ((r + r0) ** 2 + (z - z0) ** 2)


def _cases():
    """(r, z, n_r, n_z, r0, z0) covering all regimes."""
    rng = np.random.default_rng(1234)
    out = []

    def normal():
        t = rng.uniform(0, 2 * np.pi)
        return math.cos(t), math.sin(t)

    for i in range(12):  # far / generic
        out.append((rng.uniform(0.05, 2), rng.uniform(-1, 1), *normal(), rng.uniform(0.05, 2), rng.uniform(-1, 1)))
    for target_m1 in [1e-6, 1e-6, 1e-6, 1e-9, 1e-12, 1e-4, 1e-2]:  # near
        r0, z0 = rng.uniform(0.2, 2), rng.uniform(-1, 1)
        ang = rng.uniform(0, 2 * np.pi)
        eps = 2 * r0 * math.sqrt(target_m1)
        out.append((r0 + eps * math.cos(ang), z0 + eps * math.sin(ang), *normal(), r0, z0))
    for _ in range(3):  # near the axis
        out.append((1e-6, rng.uniform(-1, 1), *normal(), rng.uniform(0.1, 2), rng.uniform(-1, 1)))
        out.append((rng.uniform(0.1, 2), rng.uniform(-1, 1), *normal(), 1e-6, rng.uniform(-1, 1)))
        out.append((1e-6, rng.uniform(-1, 1), *normal(), 2e-6, rng.uniform(-1, 1)))
    for _ in range(2):  # on the axis
        out.append((rng.uniform(0.1, 2), rng.uniform(-1, 1), *normal(), 0.0, rng.uniform(-1, 1)))
        out.append((0.0, rng.uniform(-1, 1), *normal(), rng.uniform(0.1, 2), rng.uniform(-1, 1)))
        out.append((0.0, 0.3, *normal(), 0.0, -0.2))
    for target_m1 in [0.5, 0.5 * (1 - 1e-12), 0.5 * (1 + 1e-12), 0.45, 0.55, 0.2, 0.35]:  # around split
        r0, z0 = rng.uniform(0.2, 2), rng.uniform(-1, 1)
        # point on the ray z = z0 + t sin(a), r = r0 + t cos(a) with given m1
        a = rng.uniform(-0.5 * np.pi, 0.5 * np.pi)
        lo, hi = 0.0, 10 * r0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if _m1(r0 + mid * math.cos(a), z0 + mid * math.sin(a), r0, z0) < target_m1:
                lo = mid
            else:
                hi = mid
        out.append((r0 + lo * math.cos(a), z0 + lo * math.sin(a), *normal(), r0, z0))
    return out


CASES = _cases()


def _eval_all(r, z, nr, nz, r0, z0):
    """All four kernels at 1-D arrays of points (padded to _PAD) -> numpy."""
    cols = [np.broadcast_to(np.asarray(x, dtype=float), np.shape(r)).ravel() for x in (r, z, nr, nz, r0, z0)]
    n = cols[0].size
    assert n <= _PAD
    a = [jnp.asarray(np.concatenate([c, np.full(_PAD - n, p)])) for c, p in zip(cols, _PAD_PT)]
    out = {
        "ls": J_LS(a[0], a[1], a[4], a[5]),
        "ld": J_LD(*a),
        "ss": J_SS(a[0], a[1], a[4], a[5]),
        "sd": J_SD(*a),
    }
    return {k: tuple(np.asarray(x)[:n] for x in v) for k, v in out.items()}


_NEEDED = {1: 3, 3: 3, 5: 3}


@jax.jit
def _u_both_jit(r, z, r0, z0):
    g = kn._geometry(r, z, r0, z0)
    closed = kn._u_closed(g, _NEEDED, jnp.asarray(True))
    far = kn._u_far(g, _NEEDED, jnp.asarray(False))
    return g, closed, far


def _u_both(r, z, r0, z0):
    """Both U(n, p) branches, forced, for all n <= 3, p in {1, 3, 5} (padded to 64)."""
    cols = [np.broadcast_to(np.asarray(x, dtype=float), np.shape(r)).ravel() for x in (r, z, r0, z0)]
    n = cols[0].size
    a = [jnp.asarray(np.concatenate([c, np.full(64 - n, p)])) for c, p in zip(cols, (1.3, 0.4, 0.5, -0.2))]
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], _u_both_jit(*a))


@functools.lru_cache(maxsize=None)
def _cases_eval():
    """All kernels at all CASES in one batched call per kernel (compiled once)."""
    return _eval_all(*(np.array(c) for c in zip(*CASES)))


def test_reference_against_scipy_quad():
    """Sanity check of the graded Gauss-Legendre reference."""
    for r, z, nr, nz, r0, z0 in [(1.0, 0.3, 0.6, 0.8, 0.7, 0.1), (1.001, 0.2, 0.0, 1.0, 1.0, 0.2005)]:
        val, _ = reference(r, z, nr, nz, r0, z0)
        P = (r - r0) ** 2 + (z - z0) ** 2
        w = math.sqrt(P / (2 * r * r0))
        pts = [x for x in (w, 10 * w, 100 * w) if x < math.pi]
        for key, idx in [("ls", ()), ("ld", ()), ("ss", (0, 0)), ("sd", (1, 0))]:
            f = lambda p: _integrands(np.array([p]), r, z, nr, nz, r0, z0)[key][idx][0]
            q = 2 * quad(f, 0, math.pi, points=pts, epsabs=0, epsrel=1e-13, limit=200)[0]
            assert abs(q - val[key][idx]) <= 1e-12 * abs(q)


def test_kernels_vs_brute_force():
    got = _cases_eval()
    worst = {}
    for i, case in enumerate(CASES):
        val, sca = reference(*case)
        for key in val:
            g = np.asarray(got[key][0][i])
            # components that vanish identically (e.g. on the axis) have sca = 0
            err = np.max(np.abs(g - val[key]) / np.where(sca[key] > 0, sca[key], 1.0))
            worst[key] = max(worst.get(key, 0.0), err)
            assert err <= TOL, (key, case, err, _m1(case[0], case[1], case[4], case[5]))
    # the real margin: measured <= 1.6e-15 (relative to int |f|)
    assert max(worst.values()) <= 2e-14, worst


def test_laplace_single_closed_form():
    # value = K(m) / (pi sqrt(Q)) exactly (scipy, m < 1/2 and m > 1/2)
    import scipy.special as sp

    r = np.array([0.3, 1.0, 1.0001, 2.0])
    z = np.array([0.2, 0.5, -0.0002, 1.0])
    r0, z0 = 1.0, 0.0
    Q = (r + r0) ** 2 + (z - z0) ** 2
    m1 = ((r - r0) ** 2 + (z - z0) ** 2) / Q
    ref = sp.ellipkm1(m1) / (np.pi * np.sqrt(Q))
    v = _eval_all(r, z, 0.0, 1.0, r0, z0)["ls"][0]
    np.testing.assert_allclose(v, ref, rtol=5e-15)


def test_branches_agree_at_split():
    """Closed form and far-pair series U(n, p) agree at m1 = M1_SPLIT to 1e-13."""
    rng = np.random.default_rng(7)
    pts = []
    for _ in range(12):
        r0, z0 = rng.uniform(0.2, 2), rng.uniform(-1, 1)
        a = rng.uniform(-0.5 * np.pi, 0.5 * np.pi)
        lo, hi = 0.0, 10 * r0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if _m1(r0 + mid * math.cos(a), z0 + mid * math.sin(a), r0, z0) < kn.M1_SPLIT:
                lo = mid
            else:
                hi = mid
        pts.append((r0 + lo * math.cos(a), z0 + lo * math.sin(a), r0, z0))
    _, closed, far = _u_both(*(np.array(c) for c in zip(*pts)))
    worst = max(float(np.max(np.abs(np.asarray(closed[k][0]) / np.asarray(far[k]) - 1))) for k in closed)
    assert worst <= 1e-13, worst


def test_far_series_against_the_trapezoid_rule():
    """The far-pair Chebyshev series against a 2000-point trapezoid rule in phi, 0 <= m <= 1/2.

    2000 points are exact to round-off (nearest singularity at Im phi = acosh(2/m - 1) >= 1.76);
    the series are fitted to a 200-point midpoint rule in theta: measured 1.5e-15, bound 4e-15.
    """
    phi = 2 * np.pi * np.arange(2000) / 2000
    u = 1 - np.cos(phi)
    worst = 0.0
    for m in (0.0, 1e-6, 0.05, 0.17, 0.3, 0.42, 0.5):
        b = 0.5 * m * 4.0  # r0 = 1: Q = P + 2 b = 4, m = 2 b / Q
        P = 4.0 - 2 * b
        g, _, far = _u_both(*(np.array([x]) for x in _point_with(P, b)))
        for (n, p), v in far.items():
            ref = 2 * np.pi * np.mean(u**n * (g["P"][0] + g["b"][0] * u) ** (-p / 2))
            worst = max(worst, abs(v[0] / ref - 1))
    assert worst <= 4e-15, worst


def _point_with(P, b):
    # r0 = 1, z0 = 0, source at (r, z) with 2 r = b and (r - 1)^2 + z^2 = P (Q = P + 2b)
    r = b / 2.0
    z = math.sqrt(P - (r - 1) ** 2)
    return r, z, 1.0, 0.0


# ------------------------------------------------------------ log coefficient
def _circle_sources(t, R=0.4, c=(1.1, 0.25), a0=0.7):
    """Points on a circle (the 'vesicle'), target at angle a0, sources at a0 + t."""
    a = a0 + t
    r, z = c[0] + R * np.cos(a), c[1] + R * np.sin(a)
    return r, z, np.cos(a), np.sin(a), c[0] + R * math.cos(a0), c[1] + R * math.sin(a0)


@pytest.mark.parametrize("key", ["ls", "ld", "ss", "sd"])
def test_log_subtracted_part_is_smooth(key):
    """value - logc (-ln m1) along the curve through the target is analytic in t.

    (i) Fit a degree-14 Chebyshev polynomial in t on [-0.1, 0.1] (40 points,
    none at t = 0): relative residual <= 1e-9, whereas the raw value (log
    singular) leaves >= 1e-4.  (ii) The smooth part converges as t -> 0 from
    both sides (successive differences shrink ~10x per decade).  (iii) For
    the single layers, logc equals the numerically extracted coefficient
    (v(t) - v(t/10)) / (lg(t) - lg(t/10)) and its known limits:
    laplace_single logc -> 1/(2 pi sqrt(Q)), stokes_single logc -> I / r0.
    Double layers: n . (x - x0) = O(t^2) is formed from rounded input
    coordinates (error ~eps), so their relative accuracy is ~eps / t^2
    (intrinsic to the data, not the kernel); they stop at t = 1e-4.
    """
    k = np.arange(1, 41)
    tt = 0.1 * np.cos(np.pi * (k - 0.5) / 40)  # Chebyshev points, none at 0
    single = key in ("ls", "ss")
    ts = 10.0 ** -np.arange(2.0, 9.0 if single else 5.0)
    t_all = np.concatenate([tt, ts, -ts])
    r, z, nr, nz, r0, z0 = _circle_sources(t_all)
    got = _eval_all(r, z, nr, nz, r0 * np.ones_like(t_all), z0 * np.ones_like(t_all))
    val, lc = (np.asarray(x) for x in got[key])
    lg = -np.log(_m1(r, z, r0, z0))
    smooth = (val - lc * lg.reshape(lg.shape + (1,) * (val.ndim - 1))).reshape(len(t_all), -1)
    flat_val = val.reshape(len(t_all), -1)
    nt = len(tt)
    V = np.polynomial.chebyshev.chebvander(tt / 0.1, 14)
    for arr, must_fit in [(smooth[:nt], True), (flat_val[:nt], False)]:
        scale = np.max(np.abs(arr), axis=0)
        coef, *_ = np.linalg.lstsq(V, arr, rcond=None)
        res = np.max(np.abs(V @ coef - arr), axis=0) / scale
        if must_fit:  # measured 2e-15 (ls), 2e-14 (ss), 9e-12 (ld), 2e-11 (sd)
            assert np.all(res <= 1e-9), res
        else:  # measured 4e-2 (ls), 5e-2 (ss), 3e-2 (ld), 3e-4 (sd)
            assert np.max(res) >= 1e-4, res
    nts = len(ts)
    for sl in (slice(nt, nt + nts), slice(nt + nts, nt + 2 * nts)):
        sm = smooth[sl]
        steps = np.max(np.abs(np.diff(sm, axis=0)), axis=1) / np.max(np.abs(sm))
        assert np.all(steps[1:] <= 0.2 * steps[:-1] + 1e-13), steps
        assert steps[-1] <= 20 * ts[-1], steps
    if single:
        i1, i2 = nt + nts - 2, nt + nts - 1  # t = 1e-7, 1e-8
        num = (val[i1] - val[i2]) / (lg[i1] - lg[i2])
        np.testing.assert_allclose(num, lc[i2], atol=1e-6 * np.max(np.abs(val[i2])))
        if key == "ls":
            Q = (r[i2] + r0) ** 2 + (z[i2] - z0) ** 2
            assert abs(lc[i2] * 2 * np.pi * math.sqrt(Q) - 1) <= 1e-9
        else:  # transverse 2-D Stokeslet
            np.testing.assert_allclose(lc[i2] * r0, np.eye(2), atol=1e-7)


def test_u_log_coefficients():
    """Every closed-form U(n, p): m1^2 (U - Ulog (-ln m1)) is analytic in m1.

    m1^2 removes the poles (L_{-5/2} ~ m1^-2); a wrong log coefficient leaves a
    m1^2 ln m1 term that a polynomial cannot fit.  Fit degree 12 on
    m1 in (0, 0.2] (window = 1) and require relative residual <= 1e-12.
    """
    k = np.arange(1, 41)
    m1 = 0.1 * (1 + np.cos(np.pi * (k - 0.5) / 40))  # Chebyshev points in (0, 0.2)
    # fixed Q = 4 r0^2: r = (1 - m1) r0, (z - z0)^2 = r0^2 (4 m1 - m1^2)
    r0 = 0.65
    g, U, _ = _u_both((1 - m1) * r0, r0 * np.sqrt(4 * m1 - m1**2), r0, 0.0)
    assert np.allclose(np.asarray(g["Q"]), 4 * r0**2, rtol=1e-14)
    m1 = np.asarray(g["P"]) / np.asarray(g["Q"])
    V = np.polynomial.chebyshev.chebvander(m1 / 0.1 - 1, 12)
    lg = -np.log(m1)
    for key, (v, lc) in U.items():
        v, lc = np.asarray(v), np.asarray(lc)
        good = m1**2 * (v - lc * lg)
        bad = m1**2 * v
        res = []
        for arr in (good, bad):
            coef, *_ = np.linalg.lstsq(V, arr, rcond=None)
            res.append(np.max(np.abs(V @ coef - arr)) / np.max(np.abs(arr)))
        # measured good ~1e-15..1e-14.  The raw U(n, 1) for n >= 1 have log
        # coefficients O(m1^n), so their unsubtracted fit is only mildly bad
        # (~1e-11 for U(3, 1)); >= 100x the subtracted residual discriminates.
        assert res[0] <= 1e-12 and res[1] >= 100 * res[0], (key, res)


def test_window():
    m1 = jnp.asarray([0.0, 0.1, 0.2, 0.3, 0.35, 0.45, 0.5, 0.7, 1.0, 3.0])
    w = np.asarray(log_window(m1))
    assert np.all(w[:3] == 1.0) and np.all(w[6:] == 0.0)
    assert np.all((w[3:6] > 0) & (w[3:6] < 1)) and np.all(np.diff(w) <= 0)
    assert abs(w[4] - 0.5) < 1e-15  # symmetric bump
    g = jax.jit(jax.vmap(jax.grad(log_window)))(m1)
    assert np.all(np.isfinite(g)) and np.all(np.abs(np.asarray(g)[[0, 1, 2, 6, 7, 8, 9]]) <= 1e-12)
    # logc vanishes wherever the far-pair branch is used
    got = _cases_eval()
    for i, case in enumerate(CASES):
        if _m1(case[0], case[1], case[4], case[5]) >= kn.M1_SPLIT:
            for key in got:
                assert np.all(got[key][1][i] == 0.0)


# ------------------------------------------------------------------ gradients
def _scalar_fn(key):
    """Scalar function of x = (r, z, n_r, n_z, r0, z0), weighting value and logc."""
    kernel = {"ls": laplace_single, "ld": laplace_double, "ss": stokes_single, "sd": stokes_double}[key]
    uses_n = key in ("ld", "sd")

    def f(x):
        if uses_n:
            v, lc = kernel(x[0], x[1], x[2], x[3], x[4], x[5])
        else:
            v, lc = kernel(x[0], x[1], x[4], x[5])
        w = jnp.arange(1, v.size + 1, dtype=v.dtype).reshape(v.shape)  # weight components
        return jnp.sum(w * v) + 0.37 * jnp.sum(w * lc)

    return f


GRAD_POINTS = np.array(
    [
        (1.3, 0.4, 0.6, 0.8, 0.5, -0.2),  # m small-ish, far-pair series
        (0.2, 1.5, 0.6, -0.8, 1.7, -0.4),  # m small
        (1.0 + 1.2e-3, 0.5 + 1.6e-3, 0.8, -0.6, 1.0, 0.5),  # m1 ~ 1e-6
        (1.0 + 2e-2, 0.5 - 1e-2, 0.8, -0.6, 1.0, 0.5),  # m1 ~ 1e-4 (window = 1)
        (1.0 + 0.45, 0.5 + 0.3, 0.0, 1.0, 1.0, 0.5),  # m1 ~ 0.07
        (1.0 + 0.6, 0.5 + 1.0, 0.0, 1.0, 1.0, 0.5),  # m1 ~ 0.3, inside the window ramp
        (0.9, 0.2, 0.6, 0.8, 0.0, -0.3),  # target on the axis
        (0.0, 0.2, 0.0, 1.0, 0.8, -0.3),  # source on the axis
        (0.0, 0.2, 0.0, 1.0, 0.0, -0.3),  # both on the axis
        (1e-6, 0.2, 0.6, 0.8, 0.8, -0.3),  # near the axis
        (0.8, 0.2, 0.6, 0.8, 1e-6, -0.3),  # target near the axis
    ]
)
# finite gradients only (FD impractical): m1 ~ 1e-12 and exactly around the split
EXTREME_POINTS = np.array([(1.0 + 1e-6, 0.5, 0.6, 0.8, 1.0, 0.5 + 1e-6)] + [CASES[i] for i in (-7, -6, -5)])
_FD = np.array([-2.0, -1.0, 1.0, 2.0])
_FD_W = np.array([1.0, -8.0, 8.0, -1.0]) / 12.0


def _grid_points():
    """(target x source) grid on a unit-sphere meridian, sources shifted by 1e-3:
    includes r = 0 and r0 = 0 (axis), near-coincident pairs and all m ranges."""
    t0 = np.linspace(0, np.pi, 9)
    t = np.linspace(0, np.pi, 17)
    T0, T = np.meshgrid(t0, t, indexing="ij")
    return np.stack([np.sin(T), np.cos(T) + 1e-3, np.sin(T), np.cos(T), np.sin(T0), np.cos(T0)], -1).reshape(-1, 6)


def _f_numpy(key, got):
    """_scalar_fn evaluated from batched kernel outputs."""
    v, lc = got[key]
    w = np.arange(1, v[0].size + 1, dtype=float).reshape(v.shape[1:])
    ax = tuple(range(1, v.ndim))
    return np.sum(w * v, axis=ax) + 0.37 * np.sum(w * lc, axis=ax)


@pytest.mark.parametrize("key", ["ls", "ld", "ss", "sd"])
def test_gradients_finite_and_match_fd(key):
    f = _scalar_fn(key)
    pts = np.concatenate([GRAD_POINTS, EXTREME_POINTS, _grid_points()])
    g_all = np.asarray(jax.jit(jax.vmap(jax.grad(f)))(jnp.asarray(pts)))
    assert np.all(np.isfinite(g_all)), key
    g = g_all[: len(GRAD_POINTS)]
    # 5-point central differences for GRAD_POINTS, all evaluated in one batch;
    # h = 1e-3 of the local length scale L: truncation (h/L)^4 ~ 1e-12,
    # rounding eps |f| / h ~ 1e-13 |f| / L.
    x = GRAD_POINTS
    dist = np.minimum(np.hypot(x[:, 0] - x[:, 4], x[:, 1] - x[:, 5]), 1.0)
    h = 1e-3 * dist
    eye = np.eye(6)
    xs = x[:, None, None, :] + _FD[None, None, :, None] * h[:, None, None, None] * eye[None, :, None, :]
    allx = np.concatenate([xs.reshape(-1, 6), x])
    fall = _f_numpy(key, _eval_all(*allx.T))
    fv = fall[: xs.size // 6].reshape(len(x), 6, 4)
    fd = np.sum(fv * _FD_W, axis=-1) / h[:, None]
    f0 = np.abs(fall[xs.size // 6 :])
    for i in range(len(x)):
        scale = f0[i] / dist[i] + np.max(np.abs(g[i]))
        np.testing.assert_allclose(g[i], fd[i], atol=1e-8 * scale, err_msg=f"{key} {x[i]}")


# ----------------------------------------------------------------- interface
def test_broadcasting_and_shapes():
    t0 = np.linspace(0.1, 3.0, 5)
    t = np.linspace(0.0, np.pi, 7)
    r0, z0 = np.sin(t0)[:, None], np.cos(t0)[:, None]
    r, z = np.sin(t)[None, :], np.cos(t)[None, :]
    nr, nz = np.sin(t)[None, :], np.cos(t)[None, :]
    args = [jnp.asarray(a) for a in (r, z, nr, nz, r0, z0)]
    a4 = [args[i] for i in (0, 1, 4, 5)]
    # shapes via abstract evaluation (no compilation)
    for kern, a, shape in [
        (laplace_single, a4, (5, 7)),
        (laplace_double, args, (5, 7)),
        (stokes_single, a4, (5, 7, 2, 2)),
        (stokes_double, args, (5, 7, 2, 2)),
    ]:
        v, lc = jax.eval_shape(kern, *a)
        assert v.shape == lc.shape == shape and v.dtype == jnp.float64
    T, lc = J_SD(*args)
    # elementwise: compare entries with the brute-force reference
    for i, j in [(0, 0), (2, 3), (4, 6)]:
        val, sca = reference(r[0, j], z[0, j], nr[0, j], nz[0, j], r0[i, 0], z0[i, 0])
        assert np.max(np.abs(T[i, j] - val["sd"]) / np.where(sca["sd"] > 0, sca["sd"], 1)) <= TOL
    # python scalars / ints accepted
    v, _ = J_LS(1, 0, 0, 1)
    assert abs(float(v) - 1 / (2 * math.sqrt(2))) <= 1e-15  # 2 pi / (4 pi sqrt(2))
