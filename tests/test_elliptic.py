"""Tests for jaxves.elliptic against scipy.special (which takes m = k^2).

Tolerance: scipy's ellipk/ellipkm1/ellipe (cephes polynomial approximations)
are accurate to a few ulp (~2e-16 relative); the AGM here is also a few ulp
(measured max 4.4e-16).  2e-14 (~100 ulp) leaves a wide margin for both while
still catching any lost digit from cancellation (e.g. E = K(1 - S) near m = 1
would give ~K eps ~ 1e-13 at m1 = 1e-300).
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special as sp

from jaxves import elliptic as el

RTOL = 2e-14
_PAD = 1024


def _padded(fn):
    """jit fn (elementwise, tuple of outputs) once for a fixed padded length.

    Unrolled AGMs are slow to compile; padding every call to the same shape
    lets all tests share one compilation per function.
    """
    jf = jax.jit(fn)

    def call(x):
        x = np.asarray(x, dtype=float)
        flat = x.ravel()
        n = flat.size
        assert n <= _PAD
        out = jf(jnp.asarray(np.concatenate([flat, np.full(_PAD - n, 0.5)])))
        return tuple(np.asarray(o)[:n].reshape(x.shape) for o in out)

    return call


def _stack_grad(fn):
    """d/dx of each output of an elementwise fn, vmapped."""
    return jax.vmap(jax.jacfwd(lambda x: jnp.stack(fn(x))))


KE = _padded(el.ellipke_from_m1)
KE_M = _padded(lambda m: (el.ellipk(m), el.ellipe(m)))
CORE5 = _padded(lambda x: el.ellip_core(x, 0.5))
CORE9 = _padded(lambda x: el.ellip_core(x, 0.9))
DKE = _padded(lambda x: tuple(_stack_grad(el.ellipke_from_m1)(x).T))
DKE_M = _padded(lambda m: tuple(_stack_grad(lambda y: (el.ellipk(y), el.ellipe(y)))(m).T))
DCORE = _padded(lambda x: tuple(_stack_grad(lambda y: el.ellip_core(y, 0.5))(x).T))
SPLIT = _padded(el.log_split)
DSPLIT = _padded(lambda x: tuple(_stack_grad(el.log_split)(x).T))


def _m1_grid():
    tiny = 10.0 ** -np.arange(300.0, 0.0, -0.5)  # 1e-300 ... 0.3
    mid = np.linspace(0.0, 1.0, 401)[1:]  # up to m1 = 1 (m = 0)
    m_small = 10.0 ** -np.arange(16.0, 0.0, -1.0)  # m -> 0 (m1 -> 1)
    return np.concatenate([tiny, mid, 1.0 - m_small, [1.0]])


def _ref_ke(m1):
    m = 1.0 - m1
    k = np.where(m1 < 0.5, sp.ellipkm1(m1), sp.ellipk(m))
    e = sp.ellipe(m)
    return k, e


def test_values_vs_scipy():
    m1 = _m1_grid()
    k, e = KE(m1)
    kref, eref = _ref_ke(m1)
    assert np.all(np.isfinite(k)) and np.all(np.isfinite(e))
    assert np.max(np.abs(k / kref - 1)) <= RTOL
    assert np.max(np.abs(e / eref - 1)) <= RTOL


def test_specific_values():
    k, e = KE([1.0, 1e-300])
    assert abs(k[0] - math.pi / 2) <= 1e-16 and abs(e[0] - math.pi / 2) <= 1e-16
    # K ~ ln 4 + (1/2)(-ln m1) as m1 -> 0, E -> 1
    assert abs(k[1] / (math.log(4) + 0.5 * 300 * math.log(10)) - 1) <= RTOL
    assert abs(e[1] - 1.0) <= 1e-15


def test_wrappers_and_shapes():
    m = np.linspace(0.0, 0.999, 37).reshape(37, 1) * np.ones((1, 3))
    kk, ee = KE_M(m)
    assert np.max(np.abs(kk / sp.ellipk(m) - 1)) <= RTOL
    assert np.max(np.abs(ee / sp.ellipe(m) - 1)) <= RTOL
    # genuinely 2-D / scalar inputs: shapes by abstract evaluation (no compile)
    for fn in (el.ellipk, el.ellipe, el.log_split, el.ellipke_from_m1):
        out = jax.eval_shape(fn, jnp.asarray(m))
        for o in out if isinstance(out, tuple) else (out,):
            assert o.shape == m.shape and o.dtype == jnp.float64
    assert jax.eval_shape(el.ellipk, 0.3).shape == ()


def test_gradients_vs_formulas():
    # m >= 1e-2 so that the reference (E - K)/(2m) does not itself cancel badly
    m1 = np.concatenate([10.0 ** -np.arange(300.0, 0.0, -3.0), np.linspace(0.01, 0.99, 99)])
    m = 1.0 - m1
    kref, eref = _ref_ke(m1)
    dk_dm = (eref - m1 * kref) / (2 * m * m1)
    de_dm = (eref - kref) / (2 * m)
    gk, ge = DKE(m1)
    assert np.all(np.isfinite(gk)) and np.all(np.isfinite(ge))
    # d/dm1 = -d/dm; the reference formulas lose up to ~K/E digits -> 1e-13
    assert np.max(np.abs(-gk / dk_dm - 1)) <= 1e-13
    assert np.max(np.abs(-ge / de_dm - 1)) <= 1e-13


def test_gradient_at_m_zero():
    # dK/dm = pi/8, dE/dm = -pi/8 at m = 0 (m1 = 1); finite (no sqrt(m) taken)
    gk, ge = DKE([1.0])
    assert abs(-gk[0] - math.pi / 8) <= 1e-15
    assert abs(-ge[0] + math.pi / 8) <= 1e-15
    gk, ge = DKE_M([0.0])
    assert abs(gk[0] - math.pi / 8) <= 1e-15 and abs(ge[0] + math.pi / 8) <= 1e-15


@pytest.mark.parametrize("m1max", [0.5, 0.9])
def test_core_consistency(m1max):
    m1 = np.concatenate([10.0 ** -np.arange(300.0, 0.0, -7.0), np.linspace(0.01, 1.0, 50)])
    k, e, kl, elog = (CORE5 if m1max == 0.5 else CORE9)(m1)
    k2, e2 = KE(m1)
    np.testing.assert_array_equal(k, k2)
    assert np.max(np.abs(e / e2 - 1)) <= 1e-15
    ok = (m1 <= m1max) & (m1 <= 0.5)  # the B&F series converge fast enough for a reference below 1/2
    kl2, el2 = _bf_log_parts(m1[ok])
    np.testing.assert_allclose(kl[ok], kl2, rtol=2e-15)
    np.testing.assert_allclose(elog[ok], el2, rtol=2e-15)
    if m1max == 0.5:
        # gradients finite everywhere including m = 0 (m1 = 1)
        assert all(np.all(np.isfinite(g)) for g in DCORE(m1))


def _bf_log_parts(m1, terms=120):
    """Kl = (1/2) sum a_j^2 m1^j, El = (1/2) sum a_{j-1} a_j m1^j (B&F 900.07; positive terms, to 1e-17 at m1 = 1/2)."""
    a = [1.0]
    for j in range(1, terms):
        a.append(a[-1] * (2 * j - 1) / (2 * j))
    kl = 0.5 * sum(a[j] ** 2 * m1**j for j in range(terms))
    elog = 0.5 * sum(a[j - 1] * a[j] * m1**j for j in range(1, terms))
    return kl, elog


def test_log_split_against_scipy():
    """K = Kr + Kl (-ln m1), E = Er + El (-ln m1) from the Chebyshev fits, 0 < m1 <= 1/2.

    Tolerances: the fits reproduce K to 1e-15 and E to 2e-15 (measured 4e-16 and 1e-15:
    the fitted AGM values carry ~5e-16); the log parts to 2e-15 against their B&F series.
    """
    m1 = np.concatenate([10.0 ** -np.arange(300.0, 0.0, -0.5), np.linspace(0.0, el.SPLIT_MAX, 401)[1:]])
    kr, kl, er, elog = SPLIT(m1)
    lg = -np.log(m1)
    kref, eref = _ref_ke(m1)
    assert np.max(np.abs((kr + kl * lg) / kref - 1)) <= 1e-15
    assert np.max(np.abs((er + elog * lg) / eref - 1)) <= 2e-15
    klref, elref = _bf_log_parts(m1)
    assert np.max(np.abs(kl / klref - 1)) <= 2e-15
    assert np.max(np.abs(elog / elref - 1)) <= 2e-15
    # the regular parts at m1 -> 0 (B&F 900.07): Kr = ln4 + (ln4 - 1) m1/4 + O(m1^2),
    # Er = 1 + (ln4 - 1/2) m1/2 + O(m1^2)
    tiny = np.concatenate([[0.0], 10.0 ** -np.arange(300.0, 7.0, -1.0)])
    kr0, _, er0, el0 = SPLIT(tiny)
    ln4 = math.log(4.0)
    assert np.max(np.abs(kr0 - (ln4 + (ln4 - 1) * tiny / 4))) <= 1e-15
    assert np.max(np.abs(er0 - (1 + (ln4 - 0.5) * tiny / 2))) <= 1e-15 and el0[0] == 0.0
    dkr, _, der, _ = DSPLIT([0.0])
    assert abs(dkr[0] - (ln4 - 1) / 4) <= 1e-12 and abs(der[0] - (ln4 - 0.5) / 2) <= 1e-12


def test_log_split_gradients():
    """d/dm1 of K and E from the split against dK/dm = (E - m1 K)/(2 m m1), dE/dm = (E - K)/(2 m).

    2e-12 of K: differentiating a degree-22 Chebyshev fit multiplies its ~1e-15 error by up
    to 22^2 = 484 at the ends of the interval (Markov's inequality); measured 5e-13.
    """
    m1 = np.concatenate([10.0 ** -np.arange(300.0, 2.0, -3.0), np.linspace(0.01, el.SPLIT_MAX, 50)])
    dkr, dkl, der, delog = DSPLIT(m1)
    kr, kl, er, elog = SPLIT(m1)
    lg = -np.log(m1)
    dk = dkr + dkl * lg - kl / m1
    de = der + delog * lg - elog / m1
    kref, eref = _ref_ke(m1)
    m = 1.0 - m1
    # relative to the terms of the reference formulas (they cancel as m1 -> 0)
    assert np.max(np.abs(-dk * (2 * m * m1) - (eref - m1 * kref)) / kref) <= 2e-12
    assert np.max(np.abs(-de * (2 * m) - (eref - kref)) / kref) <= 2e-12
