"""Chebyshev series of analytic functions on an interval: fitted once in numpy, evaluated in JAX.

f(x) ~ sum_{k <= D} c_k T_k(t), t = (2 x - lo - hi) / (hi - lo) on lo <= x <= hi.
For f analytic inside the Bernstein ellipse of parameter rho the coefficients
fall as rho^-k (Trefethen, Approximation Theory and Approximation Practice,
SIAM 2013, ch. 8), so a fixed degree reaches float64 round-off; the fits here
are least squares at 3 (D + 1) Chebyshev points, which smooths the round-off of
the fitted values. Evaluation by Clenshaw's recurrence: 2 D multiply-adds, no
division, no square root, differentiable.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def fit(fn, lo: float, hi: float, degree: int) -> tuple[np.ndarray, ...]:
    """Coefficients (c_0 ... c_D) of each function that fn(x) returns (a tuple of arrays over x)."""
    points = 3 * (degree + 1)
    t = np.cos(np.pi * (np.arange(points) + 0.5) / points)
    values = fn(lo + 0.5 * (hi - lo) * (t + 1.0))
    return tuple(np.polynomial.chebyshev.chebfit(t, v, degree) for v in values)


def evaluate(coefficients, x, lo: float, hi: float):
    """sum_k c_k T_k(t(x)) by Clenshaw's recurrence (elementwise in x)."""
    t = (2.0 * x - (lo + hi)) / (hi - lo)
    b1 = jnp.zeros_like(t)
    b2 = jnp.zeros_like(t)
    for c in coefficients[:0:-1]:
        b1, b2 = c + 2.0 * t * b1 - b2, b1
    return coefficients[0] + t * b1 - b2
