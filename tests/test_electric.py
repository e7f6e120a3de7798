"""Capacitor-membrane electrostatics against closed forms (sphere, spheroids, Schwan's law)."""
import jax.numpy as jnp
import numpy as np
import pytest

import jaxves
from jaxves import electric, geometry, quadrature


def _physics(sigma_r, eps_r=1.0):
    return jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=sigma_r, eps_r=eps_r)


@pytest.mark.parametrize("sigma_r", [0.1, 1.0, 10.0])
def test_uncharged_sphere(sigma_r):
    # phi_i = -A z, phi_e = -(r + B/r^2) cos(theta), A = 3/(2 + sigma_r), B = (1 - sigma_r)/(2 + sigma_r)
    s = geometry.sphere(32)
    cos, sin = np.asarray(s.z), np.asarray(s.r)
    st = electric.solve(s, jnp.zeros(33), 1.0, _physics(sigma_r))
    A = 3.0 / (2.0 + sigma_r)
    np.testing.assert_allclose(st.E_n_out, sigma_r * A * cos, atol=1e-11)
    np.testing.assert_allclose(st.E_n_in, A * cos, atol=1e-10)
    np.testing.assert_allclose(st.E_t_out, -A * sin, atol=1e-11)
    np.testing.assert_allclose(st.E_t_in, -A * sin, atol=1e-11)
    # tractions from the fields: tau_n = [(En_e^2 - Et^2) - (En_i^2 - Et^2)]/2, tau_t = En_e Et - En_i Et
    tau_n = 0.5 * ((sigma_r * A * cos) ** 2 - (A * cos) ** 2)
    tau_t = (sigma_r - 1.0) * A**2 * cos * (-sin)
    np.testing.assert_allclose(st.tau_n, tau_n, atol=1e-10)
    np.testing.assert_allclose(st.tau_t, tau_t, atol=1e-10)


def test_fully_charged_sphere():
    # phi_m = 1.5 cos(theta): no current, E inside 0, E_t outside -1.5 sin(theta), tau_n = -(9/8) sin^2
    s = geometry.sphere(32)
    sin = np.asarray(s.r)
    st = electric.solve(s, 1.5 * s.z, 1.0, _physics(0.1))
    # the double-layer operator is accurate to ~2e-12 on the sphere; the 2(n+1) system amplifies ~10x
    np.testing.assert_allclose(st.E_n_out, 0.0, atol=1e-10)
    np.testing.assert_allclose(st.E_n_in, 0.0, atol=1e-10)
    # E_t is the spectral derivative of phi (error ~ n x potential error)
    np.testing.assert_allclose(st.E_t_in, 0.0, atol=1e-10)
    np.testing.assert_allclose(st.E_t_out, -1.5 * sin, atol=1e-10)
    np.testing.assert_allclose(st.tau_n, -9.0 / 8.0 * sin**2, atol=1e-10)
    np.testing.assert_allclose(st.tau_t, 0.0, atol=1e-10)
    np.testing.assert_allclose(st.dphi_m_dt, 0.0, atol=1e-11)


@pytest.mark.parametrize("sigma_r", [0.1, 10.0])
def test_schwan_transient(sigma_r):
    """Integrate d phi_m/dt = E_n,out on a fixed sphere (Crank-Nicolson) against Schwan's law."""
    s = geometry.sphere(16)
    phys = _physics(sigma_r)
    rule = quadrature.rule(16)
    op = electric.operator(s, phys, rule)
    dq, q0 = op.flux_response()
    t_m = 0.5 + 1.0 / sigma_r
    steps, t_end = 400, 2.0 * t_m
    dt = t_end / steps
    eye = jnp.eye(17)
    lhs = eye + 0.5 * dt * dq
    rhs = eye - 0.5 * dt * dq
    phi = jnp.zeros(17)
    for _ in range(steps):
        phi = jnp.linalg.solve(lhs, rhs @ phi - dt * q0)
    exact = 1.5 * np.asarray(s.z) * (1.0 - np.exp(-t_end / t_m))
    rel = np.max(np.abs(np.asarray(phi) - exact)) / 1.5
    # Crank-Nicolson error (dt/t_m)^2/12 ~ 2e-6 at 200 steps per t_m
    assert rel < 1e-5


def _depolarisation(q):
    """Depolarisation factor L_z of a spheroid with axis ratio q = c/b."""
    if q > 1:
        e = np.sqrt(1 - 1 / q**2)
        return (1 - e**2) / e**3 * (np.arctanh(e) - e)
    e = np.sqrt(1 / q**2 - 1)
    return (1 + e**2) / e**3 * (e - np.arctan(e))


@pytest.mark.parametrize("q", [1.5, 0.6])
def test_steady_tmp_spheroid(q):
    """Fully charged spheroid: phi_m = z / (1 - L_z) makes the membrane current vanish."""
    s = geometry.spheroid(q, 64)
    phi_m = s.z / (1.0 - _depolarisation(q))
    st = electric.solve(s, phi_m, 1.0, _physics(0.1))
    assert float(jnp.max(jnp.abs(st.E_n_out))) < 1e-9
    assert float(jnp.max(jnp.abs(st.E_n_in))) < 1e-8


def test_conductance_term():
    s = geometry.sphere(16)
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=0.1, conductance=0.3)
    st = electric.solve(s, 1.5 * s.z, 0.0, phys)
    # field off, charged membrane: discharges through the fluids and the conductance
    np.testing.assert_allclose(st.dphi_m_dt, st.E_n_out - 0.3 * 1.5 * s.z, atol=1e-12)
