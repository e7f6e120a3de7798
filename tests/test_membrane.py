"""Bending and tension forces against the variations of energy and area (brute-force check of signs and factors)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxves import geometry, membrane


def _perturbation(shape, l):
    """A smooth axisymmetric normal displacement field v = P_l-like(cos alpha) n."""
    geo = shape.geometry()
    alpha = jnp.pi * jnp.arange(shape.n + 1) / shape.n
    g = jnp.cos(l * alpha) + 0.3
    return g * geo.n_r, g * geo.n_z


@pytest.mark.parametrize("q,l", [(1.6, 2), (0.6, 3), (1.3, 4)])
def test_bending_force_is_minus_energy_variation(q, l):
    """d E_b(X + eps v)/d eps = -(1/(8 pi chi)) int f_b . v dA (E_b in units of 8 pi kappa, chi <-> kappa)."""
    s = geometry.spheroid(q, 64)
    vr, vz = _perturbation(s, l)
    chi = 0.37

    def energy(eps):
        return geometry.bending_energy(geometry.Shape((s.r + eps * vr).at[0].set(0.0).at[-1].set(0.0), s.z + eps * vz))

    dE = jax.grad(energy)(0.0)
    fr, fz = membrane.bending_force(s, chi)
    work = geometry.surface_integral(fr * vr + fz * vz, s)
    np.testing.assert_allclose(dE, -work / (8 * np.pi * chi), rtol=1e-9)


def test_bending_force_vanishes_on_sphere():
    fr, fz = membrane.bending_force(geometry.sphere(32, radius=1.7), 1.0)
    assert float(jnp.max(jnp.abs(fr)) + jnp.max(jnp.abs(fz))) < 1e-10


@pytest.mark.parametrize("q", [1.5, 0.7])
def test_tension_force_is_minus_area_variation(q):
    """For uniform zeta, int f_t . v dA = -zeta dA/d eps; for a sphere f_t = -2 zeta n (pulled inward)."""
    s = geometry.spheroid(q, 64)
    vr, vz = _perturbation(s, 2)
    zeta = 0.8
    dA = jax.grad(lambda e: geometry.area(geometry.Shape((s.r + e * vr).at[0].set(0.0).at[-1].set(0.0), s.z + e * vz)))(0.0)
    fr, fz = membrane.tension_force(s, jnp.full(65, zeta))
    np.testing.assert_allclose(geometry.surface_integral(fr * vr + fz * vz, s), -zeta * dA, rtol=1e-11)
    sphere = geometry.sphere(16)
    fr, fz = membrane.tension_force(sphere, jnp.full(17, zeta))
    geo = sphere.geometry()
    np.testing.assert_allclose(fr * geo.n_r + fz * geo.n_z, -2 * zeta, atol=1e-12)


def test_tension_matrix_matches_force():
    s = geometry.spheroid(1.4, 32)
    zeta = jnp.cos(jnp.pi * jnp.arange(33) / 32) ** 2
    fr, fz = membrane.tension_force(s, zeta)
    np.testing.assert_allclose(membrane.tension_matrix(s.geometry()) @ zeta, jnp.concatenate([fr, fz]), atol=1e-12)


def test_surface_divergence():
    """div_s of the rigid translation is 0; of the field x (r e_r + z e_z) it is 2; of n on the unit sphere 2."""
    s = geometry.spheroid(1.5, 48)
    zero = jnp.zeros(49)
    np.testing.assert_allclose(membrane.surface_divergence(s, zero, jnp.ones(49)), 0.0, atol=1e-11)
    np.testing.assert_allclose(membrane.surface_divergence(s, s.r, s.z), 2.0, atol=1e-11)
    # area rate: int div_s u dA = dA/dt for u = v (normal perturbation)
    vr, vz = _perturbation(s, 2)
    dA = jax.grad(lambda e: geometry.area(geometry.Shape((s.r + e * vr).at[0].set(0.0).at[-1].set(0.0), s.z + e * vz)))(0.0)
    np.testing.assert_allclose(geometry.surface_integral(membrane.surface_divergence(s, vr, vz), s), dA, rtol=1e-10)
