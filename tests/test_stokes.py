"""Stokes single/double layer operators against identities on closed surfaces."""
import jax.numpy as jnp
import numpy as np
import pytest

import jaxves
from jaxves import geometry, quadrature, stokes


@pytest.mark.parametrize("n", [16, 32, 64])
def test_single_layer_of_constant_force_on_sphere(n):
    """int_S G_ij dS = (16 pi a / 3) delta_ij for x0 on a sphere of radius a (uniform interior translation)."""
    s = geometry.sphere(n, radius=1.3)
    M = quadrature.stokes_single(quadrature.rule(n), s)
    zero, one = jnp.zeros(n + 1), jnp.ones(n + 1)
    u = M @ jnp.concatenate([zero, one])
    np.testing.assert_allclose(u[: n + 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(u[n + 1:], 16 * np.pi * 1.3 / 3, rtol=1e-13)


@pytest.mark.parametrize("q", [1.0, 1.8, 0.55])
def test_single_layer_of_normal_vanishes(q):
    """int G . n dA = 0 on any closed surface (incompressibility)."""
    s = geometry.spheroid(q, 64)
    geo = s.geometry()
    u = quadrature.stokes_single(quadrature.rule(64), s) @ jnp.concatenate([geo.n_r, geo.n_z])
    assert float(jnp.max(jnp.abs(u))) < 1e-10


@pytest.mark.parametrize("q", [1.0, 1.6])
def test_double_layer_of_translation(q):
    """(1/8 pi) int T_ijk n_k dA = -delta_ij / 2 on the surface (rigid translation; Pozrikidis eq. 2.3.19)."""
    s = geometry.spheroid(q, 64)
    D = quadrature.stokes_double(quadrature.rule(64), s)
    u = D @ jnp.concatenate([jnp.zeros(65), jnp.ones(65)]) / (8 * np.pi)
    np.testing.assert_allclose(u[65:], -0.5, atol=1e-9)
    np.testing.assert_allclose(u[:65], 0.0, atol=1e-9)


def test_velocity_api_and_tense_sphere():
    """A tense sphere pushes the fluid inward: f = -2 zeta n gives zero flow (uniform pressure jump)."""
    s = geometry.sphere(32)
    geo = s.geometry()
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=0.0, sigma_r=0.1)
    ur, uz = stokes.velocity(s, (-2 * geo.n_r, -2 * geo.n_z), phys)
    assert float(jnp.max(jnp.abs(ur)) + jnp.max(jnp.abs(uz))) < 1e-11
    # a P2 normal force on the sphere: inward at the poles, outward at the equator -> oblate flow
    p2 = 0.5 * (3 * s.z**2 - 1)
    ur, uz = stokes.velocity(s, (-p2 * geo.n_r, -p2 * geo.n_z), phys)
    un = ur * geo.n_r + uz * geo.n_z
    assert float(un[0]) < 0 and float(un[16]) > 0


@pytest.mark.parametrize("lam", [1.0, 0.1, 3.0, 10.0])
def test_hadamard_rybczynski_drop(lam):
    """Normal force cos(theta) n on a spherical drop: u.n = U cos(theta), U = 2(1+lam)/(3(2+3 lam)).

    Hadamard-Rybczynski: U = F (1+lam) / (2 pi mu a (2 + 3 lam)) with total force F = 4 pi/3.
    lam != 1 exercises the double layer and the second-kind solve.
    """
    s = geometry.sphere(32)
    geo = s.geometry()
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=0.0, sigma_r=0.1, lam=lam)
    ur, uz = stokes.velocity(s, (s.z * geo.n_r, s.z * geo.n_z), phys)
    U = 2 * (1 + lam) / (3 * (2 + 3 * lam))
    np.testing.assert_allclose(ur * geo.n_r + uz * geo.n_z, U * s.z, atol=1e-12)


@pytest.mark.parametrize("n", [16, 24])
def test_mirror_symmetric_operators_match_general_path(n):
    """Upper-half kernel rows plus mirroring reproduce every full operator on an up-down symmetric shape.

    Tolerance: the single layers agree to ~1e-14 of their largest entry; the
    double layers, whose entries next to the target are differences of
    O(1/m1) terms, to ~1e-12 (measured 1.1e-12 and 2.7e-12 at n = 16), so
    1e-10 bounds round-off and would catch any sign or index error (O(1)).
    """
    from jaxves.shapes import stress_free_shape

    shape = geometry.with_resolution(stress_free_shape(0.9, "prolate", n=32), n)
    assert geometry.is_symmetric(shape)
    q = quadrature.rule(n)
    full, half = quadrature.layer_operators(q, shape), quadrature.layer_operators(q, shape, mirror=True)
    for name, tol in (("laplace_single", 1e-13), ("laplace_double", 1e-10), ("stokes_single", 1e-13)):
        a, b = getattr(full, name), getattr(half, name)
        assert float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(a))) < tol, name
    a, b = quadrature.stokes_double(q, shape), quadrature.stokes_double(q, shape, mirror=True)
    assert float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(a))) < 1e-10
    phys = jaxves.Physics(lam=5.0)
    a, b = stokes.mobility(shape, phys, q, False), stokes.mobility(shape, phys, q, False, mirror=True)
    assert float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(a))) < 1e-10
