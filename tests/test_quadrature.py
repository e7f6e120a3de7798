"""Assembled boundary-integral operators against analytic results, with convergence in n.

Sphere: S[P_l] = P_l/(2l+1) and D[P_l] = -P_l/(2(2l+1)) (direct value), since
dG/dn = -G/(2a) on a sphere. Non-spherical shapes: Green's third identity for
functions harmonic inside, (1/2) u = S[du/dn] - D[u], and the Lorentz
reciprocal identity for an interior Stokes flow, both exact for every closed
surface.
"""
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.polynomial.legendre import legval

from jaxves import geometry, quadrature


@pytest.mark.parametrize("l", [0, 1, 2, 5])
def test_sphere_layers_of_legendre_densities(l):
    n = 32
    s = geometry.sphere(n)
    ops = quadrature.layer_operators(quadrature.rule(n), s)
    p = legval(np.asarray(s.z), np.eye(l + 1)[l])
    np.testing.assert_allclose(ops.laplace_single @ p, p / (2 * l + 1), atol=1e-13)
    np.testing.assert_allclose(ops.laplace_double @ p, -p / (2 * (2 * l + 1)), atol=5e-12)
    # the fused evaluation equals the separate assemblies
    np.testing.assert_allclose(ops.laplace_single, quadrature.laplace_single(quadrature.rule(n), s), atol=1e-15)
    np.testing.assert_allclose(ops.stokes_single, quadrature.stokes_single(quadrature.rule(n), s), atol=1e-13)


def _green_identity_error(shape):
    """max |S[du/dn] - D[u] - u/2| for u = z^2 - r^2/2 + z (harmonic)."""
    geo = shape.geometry()
    r, z = shape.r, shape.z
    u = z**2 - 0.5 * r**2 + z
    dudn = (-r) * geo.n_r + (2 * z + 1) * geo.n_z
    ops = quadrature.layer_operators(quadrature.rule(shape.n), shape)
    return float(jnp.max(jnp.abs(ops.laplace_single @ dudn - ops.laplace_double @ u - 0.5 * u)))


def _lorentz_identity_error(shape):
    """Interior straining flow u = (r, -2z), sigma = diag(2, 2, -4): (1/2)u = (1/8pi) S[sigma.n] - (1/8pi) D[u].

    (Outward normal; with u = const and sigma = 0 this is the rigid-translation identity D[1]/8pi = -1/2.)
    """
    geo = shape.geometry()
    u = jnp.concatenate([shape.r, -2 * shape.z])
    traction = jnp.concatenate([2 * geo.n_r, -4 * geo.n_z])
    q = quadrature.rule(shape.n)
    lhs = quadrature.stokes_single(q, shape) @ traction / (8 * np.pi) - quadrature.stokes_double(q, shape) @ u / (8 * np.pi)
    return float(jnp.max(jnp.abs(lhs - 0.5 * u)))


@pytest.mark.parametrize("q", [1.8, 0.5])
def test_identities_on_spheroids_converge_spectrally(q):
    errors = [(_green_identity_error(geometry.spheroid(q, n)), _lorentz_identity_error(geometry.spheroid(q, n)))
              for n in (16, 32, 64)]
    green, lorentz = np.array(errors).T
    assert green[-1] < 1e-10 and lorentz[-1] < 1e-9
    # spectral: each doubling of n gains at least two orders of magnitude until round-off
    assert green[1] < max(green[0] * 1e-2, 1e-11) and lorentz[1] < max(lorentz[0] * 1e-2, 1e-10)


def test_identities_on_a_stress_free_shape():
    from jaxves.shapes import stress_free_shape

    for branch in ("prolate", "oblate"):
        s = stress_free_shape(0.9, branch, n=48)
        assert _green_identity_error(s) < 1e-10
        assert _lorentz_identity_error(s) < 1e-9
