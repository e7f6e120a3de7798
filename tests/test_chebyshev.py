"""jaxves.chebyshev: least-squares Chebyshev fits (numpy) and their Clenshaw evaluation (JAX).

References: numpy's chebval of the same coefficients (the evaluation), and functions with known
convergence: exp on [-1, 2] (entire: coefficients fall super-geometrically, degree 20 reaches
round-off) and 1/(3 - x) on [0, 1] (a pole at x = 3: Bernstein parameter rho = 5 + sqrt(24),
error ~ rho^-D, degree 20 gives ~1e-20, round-off again). Tolerances: a few ulp times the
Lebesgue-type growth of a degree-20 fit, 1e-14.
"""
import jax
import jax.numpy as jnp
import numpy as np

from jaxves import chebyshev


def test_fit_and_evaluate_reach_round_off():
    x = np.linspace(-1.0, 2.0, 1001)
    (coefficients,) = chebyshev.fit(lambda v: (np.exp(v),), -1.0, 2.0, 20)
    got = np.asarray(jax.jit(lambda v: chebyshev.evaluate(coefficients, v, -1.0, 2.0))(jnp.asarray(x)))
    assert np.max(np.abs(got - np.exp(x))) < 1e-14 * np.exp(2.0)  # absolute, on the scale of max |f|
    reference = np.polynomial.chebyshev.chebval((2 * x - 1.0) / 3.0, coefficients)
    assert np.max(np.abs(got - reference)) < 1e-14 * np.max(np.abs(reference))


def test_several_functions_and_a_pole_outside_the_interval():
    x = np.linspace(0.0, 1.0, 501)
    exp_c, pole_c = chebyshev.fit(lambda v: (np.exp(-v), 1.0 / (3.0 - v)), 0.0, 1.0, 20)
    assert np.max(np.abs(np.asarray(chebyshev.evaluate(exp_c, jnp.asarray(x), 0.0, 1.0)) * np.exp(x) - 1)) < 1e-14
    assert np.max(np.abs(np.asarray(chebyshev.evaluate(pole_c, jnp.asarray(x), 0.0, 1.0)) * (3.0 - x) - 1)) < 1e-14
    # the derivative through Clenshaw (forward mode) against the exact one
    slope = jax.vmap(jax.grad(lambda v: chebyshev.evaluate(pole_c, v, 0.0, 1.0)))(jnp.asarray(x))
    assert np.max(np.abs(np.asarray(slope) * (3.0 - x) ** 2 - 1)) < 1e-12
