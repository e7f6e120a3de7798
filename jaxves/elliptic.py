"""Complete elliptic integrals K(m), E(m) (parameter m = k^2) in float64 JAX.

K(m) = int_0^{pi/2} (1 - m sin^2 t)^{-1/2} dt,  E(m) = int_0^{pi/2} (1 - m sin^2 t)^{1/2} dt.

The entry points take the complementary parameter m1 = 1 - m, which
callers should form directly (e.g. m1 = P/Q for ring kernels) to avoid
cancellation as m -> 1.  The reference evaluation is an unrolled
arithmetic-geometric mean (fixed number of steps, no while_loop), so jax.grad /
jit / vmap work and the result is elementwise on arrays.  The ring kernels use
``log_split``: K and E split as Kr + Kl (-ln m1), Er + El (-ln m1) on
0 <= m1 <= 1/2, each part a Chebyshev series fitted once (at import, in numpy)
to the AGM: about 90 multiply-adds and one log instead of two AGMs (28 square
roots and 28 divisions).

Sources: AGM for K and E, Abramowitz & Stegun (1964) 17.6.1-17.6.4; Legendre's
relation E K' + E' K - K K' = pi/2 (A&S 17.3.13); logarithmic expansion near
m = 1, Byrd & Friedman (1971) 900.07 / A&S 17.3.26, 17.3.36.
"""
import math

import jax.numpy as jnp
import numpy as np

from . import chebyshev

__all__ = [
    "ellipke_from_m1",
    "ellipk",
    "ellipe",
    "ellip_core",
    "log_split",
]

# AGM with b0 = sqrt(m1) converges to |a - b| <= eps a in 12 steps for
# m1 = 1e-300 (quadratic convergence after ~log2(log(1/m1)) steps); 14 is safe.
_AGM_STEPS = 14
# Below this m1 the E(m) = K(1 - S) form cancels (S -> 1); use Legendre instead.
_M1_LEGENDRE = 0.5


def _agm(b0sq, c0sq, xp=jnp):
    """AGM with a0 = 1, b0 = sqrt(b0sq), c0^2 = c0sq (= 1 - b0sq), in array module xp.

    Returns (K, S) with K = pi / (2 a_inf) and S = sum_{n>=0} 2^{n-1} c_n^2,
    so that E = K (1 - S)  (A&S 17.6.3-17.6.4).  c_{n+1} = c_n^2 / (4 a_{n+1})
    is used instead of (a_n - b_n)/2 (no cancellation, no sqrt of c0sq).
    """
    a = xp.ones_like(b0sq)
    b = xp.sqrt(b0sq)
    csq = c0sq
    s = 0.5 * csq
    w = 0.5
    for _ in range(_AGM_STEPS):
        a_new = 0.5 * (a + b)
        b = xp.sqrt(a * b)
        csq = (csq * csq) / (16.0 * a_new * a_new)
        a = a_new
        w = 2.0 * w
        s = s + w * csq
    return (0.5 * math.pi) / a, s


def ellip_core(m1, m1_max=_M1_LEGENDRE):
    """K(m), E(m) and the log coefficients Kl, El from two AGMs (m = 1 - m1).

    Returns (K, E, Kl, El).  K, E are accurate (~1e-15 relative) for 0 < m1 <= 1.
    Kl = K(m1')/pi and El = (K(m1') - E(m1'))/pi are evaluated at
    m1' = min(m1, m1_max) (require 0.5 <= m1_max < 1), i.e. they are the true
    log coefficients only where m1 <= m1_max; elsewhere they are finite
    substitutes with finite gradients (this keeps sqrt(m) away from m = 0).
    For m1 < 0.5, E is obtained from Legendre's relation
    E = K S' + pi / (2 K') with primes at parameter m1 (sum of positive
    terms), since K (1 - S) cancels as m -> 1.
    """
    m1 = jnp.asarray(m1)
    m1c = jnp.minimum(m1, m1_max)
    # both AGMs in one stacked pass: parameter m (b0^2 = m1) and the
    # complementary one at parameter m1c (b0^2 = 1 - m1c >= 1 - m1_max, safe)
    ks, ss = _agm(jnp.stack([m1, 1.0 - m1c]), jnp.stack([1.0 - m1, m1c]))
    k, kp = ks[0], ks[1]
    s, sp = ss[0], ss[1]
    e_direct = k * (1.0 - s)
    e_leg = k * sp + (0.5 * math.pi) / kp
    e = jnp.where(m1 < _M1_LEGENDRE, e_leg, e_direct)
    kl = kp / math.pi
    el = kp * sp / math.pi
    return k, e, kl, el


def ellipke_from_m1(m1):
    """(K(m), E(m)) as functions of the complementary parameter m1 = 1 - m.

    Domain 0 < m1 <= 1 (m1 = 1 is m = 0).  AGM (A&S 17.6): a0 = 1,
    b0 = sqrt(m1), c0^2 = m; K = pi/(2 a_N), E = K (1 - sum 2^{n-1} c_n^2);
    for m1 < 1/2, E = K S' + pi/(2 K') (Legendre relation, A&S 17.3.13).
    Relative accuracy ~1e-15 over the whole range (tested to 2e-14 against
    scipy down to m1 = 1e-300).  Differentiable; no sqrt(m) is taken.
    """
    k, e, _, _ = ellip_core(m1)
    return k, e


def ellipk(m):
    """K(m) for 0 <= m < 1 (uses m1 = 1 - m; prefer ellipke_from_m1 near m = 1)."""
    m = jnp.asarray(m)
    return ellipke_from_m1(1.0 - m)[0]


def ellipe(m):
    """E(m) for 0 <= m < 1 (uses m1 = 1 - m; prefer ellipke_from_m1 near m = 1)."""
    m = jnp.asarray(m)
    return ellipke_from_m1(1.0 - m)[1]


#: Chebyshev degree of the log_split fits (max relative error of K and E 4e-16 / 1e-15, test_elliptic)
_SPLIT_DEGREE = 22
#: upper end of log_split's range in m1 (the ring kernels' closed-form range, kernels.M1_SPLIT)
SPLIT_MAX = 0.5


def _split_parts(m1):
    """Kr, Kl, Er and El / m1 at 0 < m1 <= 1/2 from the numpy AGM.

    K(m) at m = 1 - m1, Kl = K(m1)/pi, El = K(m1) S(m1)/pi = (K(m1) - E(m1))/pi and
    E(m) = K(m) S(m1) + pi / (2 K(m1)) (Legendre's relation, A&S 17.3.13).
    El = m1/4 + O(m1^2): El / m1 keeps its relative accuracy as m1 -> 0.
    """
    k, _ = _agm(m1, 1.0 - m1, xp=np)
    k_c, s_c = _agm(1.0 - m1, m1, xp=np)
    e = k * s_c + 0.5 * math.pi / k_c
    kl, el = k_c / math.pi, k_c * s_c / math.pi
    log = -np.log(m1)
    return k - kl * log, kl, e - el * log, el / m1


_SPLIT = chebyshev.fit(_split_parts, 0.0, SPLIT_MAX, _SPLIT_DEGREE)


def log_split(m1):
    """(Kr, Kl, Er, El) with K(m) = Kr + Kl (-ln m1) and E(m) = Er + El (-ln m1), 0 <= m1 <= 1/2.

    The four parts are analytic in m1 (Byrd & Friedman 900.07: Kl = (1/2) sum a_j^2 m1^j,
    El = (1/2) sum a_{j-1} a_j m1^j, a_j = (1/2)_j / j!, Kr -> ln 4, Er -> 1 as m1 -> 0;
    their singularity nearest the interval is the log at m1 = 1, so the
    Chebyshev terms fall as 5.8^-k): Chebyshev series of degree 22 fitted at import to
    the AGM. No log is taken here: the caller forms -ln m1 (m1 > 0) once.
    """
    m1 = jnp.asarray(m1)
    kr, kl, er, el_over_m1 = (chebyshev.evaluate(c, m1, 0.0, SPLIT_MAX) for c in _SPLIT)
    return kr, kl, er, m1 * el_over_m1
