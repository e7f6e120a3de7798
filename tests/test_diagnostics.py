"""Legendre shape modes and the transition sequence."""
import jax.numpy as jnp
import numpy as np

from jaxves import diagnostics, geometry


def test_legendre_modes_of_a_prescribed_polar_shape():
    """r_s(theta) = 1 + 0.1 P_2 + 0.03 P_4 (parametrised by theta itself) returns exactly those modes."""
    n = 64
    theta = jnp.pi * jnp.arange(n + 1) / n
    x = jnp.cos(theta)
    p2, p4 = 0.5 * (3 * x**2 - 1), (35 * x**4 - 30 * x**2 + 3) / 8
    radius = 1 + 0.1 * p2 + 0.03 * p4
    shape = geometry.Shape((radius * jnp.sin(theta)).at[0].set(0.0).at[-1].set(0.0), radius * x)
    # the centroid of this shape is at z = 0 by symmetry
    modes = diagnostics.legendre_modes(shape, lmax=6)
    np.testing.assert_allclose(modes, [1, 0, 0.1, 0, 0.03, 0, 0], atol=1e-12)


def test_legendre_modes_of_a_sphere():
    modes = diagnostics.legendre_modes(geometry.sphere(32, radius=1.3), lmax=4)
    np.testing.assert_allclose(modes, [1.3, 0, 0, 0, 0], atol=1e-13)


def test_transition_sequence_with_hysteresis():
    t = np.linspace(0, 10, 1001)
    assert diagnostics.transition_sequence(1.5 + 0 * t) == "P"
    assert diagnostics.transition_sequence(1 + 0.5 * np.cos(t)) == "POPO"  # cos: + - + - over [0, 10]
    assert diagnostics.transition_sequence(0.8 + 0 * t) == "O"
    # wiggles within the hysteresis band around 1 do not count
    assert diagnostics.transition_sequence(1 + 1e-4 * np.sin(50 * t) + 0.01) == "P"
    assert diagnostics.transition_sequence(np.array([1.2, 0.9, np.nan])) == "PO"
