"""Geometry of axisymmetric shapes against closed forms (sphere, spheroids).

Analytic references: the spheroid x^2/b^2 + z^2/c^2 = 1 in its parametric angle
t (r = b sin t, z = c cos t), with D(t) = sqrt(b^2 cos^2 t + c^2 sin^2 t):
k1 = b c / D^3 (meridional), k2 = c / (b D) (azimuthal), K = k1 k2 = c^2 / D^4,
and Lap_s f = (1/(r D)) d/dt (r f_t / D) = (f_tt + f_t (cot t - D_t / D)) / D^2,
-> 2 f_tt / D^2 on the axis. The derivatives of H(t) are written out by hand
below and cross-checked against 8th-order finite differences of H(t).
"""
import math
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

from jaxves import geometry as g
from jaxves import spectral
from jaxves._checks import X64_HINT

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ---------------------------------------------------------------------------
# Closed forms
# ---------------------------------------------------------------------------
def semi_axes(q):
    """Equatorial b and axial c semi-axes of the unit-volume spheroid of aspect ratio q."""
    return q ** (-1.0 / 3.0), q ** (2.0 / 3.0)


def spheroid_area(b, c):
    if abs(c - b) < 1e-15:
        return 4.0 * math.pi * b**2
    if c > b:  # prolate
        e = math.sqrt(1.0 - b**2 / c**2)
        return 2.0 * math.pi * b**2 * (1.0 + c / (b * e) * math.asin(e))
    e = math.sqrt(1.0 - c**2 / b**2)  # oblate
    return 2.0 * math.pi * b**2 * (1.0 + (1.0 - e**2) / e * math.atanh(e))


def _D(b, c, t):
    return np.sqrt(b**2 * np.cos(t) ** 2 + c**2 * np.sin(t) ** 2)


def analytic_curvatures(b, c, t):
    """k1, k2, H, K and Lap_s H of the spheroid at parametric angles t (poles included)."""
    t = np.asarray(t, dtype=float)
    kap = c**2 - b**2
    D = _D(b, c, t)
    D1 = kap * np.sin(t) * np.cos(t) / D
    D2 = (kap * np.cos(2 * t) - D1**2) / D
    k1 = b * c / D**3
    k2 = c / (b * D)
    H = 0.5 * (k1 + k2)
    # H = (1/2)(b c D^-3 + (c/b) D^-1): first and second t-derivatives
    f1 = 0.5 * (-3 * b * c * D**-4 - (c / b) * D**-2) * D1
    f2 = 0.5 * ((12 * b * c * D**-5 + 2 * (c / b) * D**-3) * D1**2 + (-3 * b * c * D**-4 - (c / b) * D**-2) * D2)
    pole = np.abs(np.sin(t)) < 1e-12
    st = np.where(pole, 1.0, np.sin(t))
    lap = np.where(pole, 2 * f2 / D**2, (f2 + f1 * (np.cos(t) / st - D1 / D)) / D**2)
    return k1, k2, H, k1 * k2, lap


def fd_laplacian_of_H(b, c, t, h=2e-3):
    """Lap_s H by 8th-order central differences of the analytic H(t) (interior t or the pole t = 0)."""
    co1 = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])
    co2 = np.array([-1 / 560, 8 / 315, -1 / 5, 8 / 5, -205 / 72, 8 / 5, -1 / 5, 8 / 315, -1 / 560])
    tt = np.asarray(t, dtype=float)[:, None] + np.arange(-4, 5) * h
    D = _D(b, c, tt)
    Hs = 0.5 * (b * c / D**3 + c / (b * D))
    f1 = Hs @ co1 / h
    f2 = Hs @ co2 / h**2
    t = np.asarray(t, dtype=float)
    D0 = _D(b, c, t)
    D1 = (c**2 - b**2) * np.sin(t) * np.cos(t) / D0
    pole = np.abs(np.sin(t)) < 1e-12
    st = np.where(pole, 1.0, np.sin(t))
    return np.where(pole, 2 * f2 / D0**2, (f2 + f1 * (np.cos(t) / st - D1 / D0)) / D0**2)


def parametric_spheroid(q, n):
    """Spheroid sampled at its parametric angle t = alpha (exact low-order trigonometric series)."""
    b, c = semi_axes(q)
    a = spectral.nodes(n)
    r = np.sin(a) * b
    r[0] = r[-1] = 0.0
    return g.Shape(jnp.asarray(r), jnp.asarray(c * np.cos(a))), b, c


def node_angles(shape, b, c):
    """Parametric angle t of each node of a shape lying on the spheroid (b, c)."""
    r, z = map(np.asarray, shape.points())
    return np.arctan2(r / b, z / c)


def max_err(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


QS = [0.3, 0.5, 0.8, 1.25, 2.0, 3.0]


# ---------------------------------------------------------------------------
# Sphere
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("radius", [1.0, 0.7])
def test_sphere_exact(radius):
    s = g.sphere(32, radius)
    geo = s.geometry()
    for f in (geo.k1, geo.k2, geo.H):
        assert max_err(f, 1.0 / radius) < 1e-12
    assert max_err(geo.K, 1.0 / radius**2) < 1e-12
    assert abs(s.area - 4 * math.pi * radius**2) < 1e-13
    assert abs(s.volume - 4 / 3 * math.pi * radius**3) < 1e-13
    assert abs(s.reduced_volume - 1.0) < 1e-14
    assert abs(s.bending_energy() - 1.0) < 1e-13
    assert abs(s.aspect_ratio - 1.0) < 1e-14
    # Lap_s H = 0; the roundoff of H (~1e-14) is amplified by the two extra derivatives (~n^2)
    assert max_err(g.surface_laplacian(geo.H, geo), 0.0) < 3e-10 / radius**4
    # outward normal and tangent
    r, z = s.points()
    assert max_err(geo.n_r, r / radius) < 1e-14 and max_err(geo.n_z, z / radius) < 1e-14
    assert max_err(geo.t_r * geo.n_r + geo.t_z * geo.n_z, 0.0) < 1e-15


# ---------------------------------------------------------------------------
# Spheroids: areas, volumes, curvatures
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("q", QS)
def test_parametric_spheroid_machine_precision(q):
    shape, b, c = parametric_spheroid(q, 64)
    geo = shape.geometry()
    k1, k2, H, K, _ = analytic_curvatures(b, c, spectral.nodes(64))
    assert max_err(geo.k1, k1) < 1e-11
    assert max_err(geo.k2, k2) < 1e-11
    assert max_err(geo.H, H) < 1e-11
    assert max_err(geo.K, K) < 1e-10
    assert abs(shape.aspect_ratio - q) < 1e-13
    # integrals: the area and Gauss-Bonnet integrands (via ds/dalpha) are not trigonometric
    # polynomials; the most eccentric cases need n = 128 for machine precision
    n_fine = 128 if q in (0.3, 3.0) else 64
    shape_f, _, _ = parametric_spheroid(q, n_fine)
    area = spheroid_area(b, c)
    assert abs(shape_f.area - area) / area < 1e-14
    assert abs(shape_f.volume - 4 / 3 * math.pi) < 1e-14
    nu = 3 * math.sqrt(4 * math.pi) * (4 / 3 * math.pi) / area**1.5
    assert abs(shape_f.reduced_volume - nu) < 1e-14
    assert abs(g.surface_integral(shape_f.geometry().K, shape_f) - 4 * math.pi) < 1e-12  # Gauss-Bonnet


@pytest.mark.parametrize("q", [0.5, 0.8, 1.25, 2.0])
def test_equal_arclength_spheroid(q):
    """jaxves.spheroid (nodes at equal arclength) against the analytic curvatures at its node angles."""
    shape = g.spheroid(q, 128)
    b, c = semi_axes(q)
    r, z = map(np.asarray, shape.points())
    assert np.max(np.abs((r / b) ** 2 + (z / c) ** 2 - 1.0)) < 1e-13  # nodes on the ellipse
    t = node_angles(shape, b, c)
    geo = shape.geometry()
    k1, k2, H, K, lap = analytic_curvatures(b, c, t)
    assert max_err(geo.k1, k1) < 1e-10
    assert max_err(geo.k2, k2) < 1e-10
    assert max_err(geo.H, H) < 1e-10
    assert max_err(geo.K, K) < 1e-10
    area = spheroid_area(b, c)
    assert abs(shape.area - area) / area < 1e-13
    assert abs(shape.volume - 4 / 3 * math.pi) < 1e-13
    assert abs(g.surface_integral(geo.K, shape, geo) - 4 * math.pi) < 1e-12
    assert abs(shape.aspect_ratio - q) < 1e-13
    s = np.asarray(g.arclength(shape))
    assert max_err(np.diff(s), s[-1] / 128) < 1e-12


@pytest.mark.parametrize("q", [0.5, 2.0, 3.0])
def test_bending_energy_vs_quadrature(q):
    shape, b, c = parametric_spheroid(q, 128)
    x, w = np.polynomial.legendre.leggauss(400)  # independent Gauss-Legendre quadrature in t
    t = (x + 1) * math.pi / 2
    H = analytic_curvatures(b, c, t)[2]
    ref = 2 * math.pi * np.sum(w * math.pi / 2 * H**2 * b * np.sin(t) * _D(b, c, t)) / (4 * math.pi)
    assert abs(shape.bending_energy() - ref) < 1e-12


# ---------------------------------------------------------------------------
# Surface Laplacian of H
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("q", [0.3, 0.5, 2.0, 3.0])
def test_analytic_laplacian_matches_finite_differences(q):
    """The hand-derived Lap_s H agrees with 8th-order finite differences (interior and pole)."""
    b, c = semi_axes(q)
    t = np.concatenate([[0.0], np.linspace(0.05, math.pi - 0.05, 15)])
    lap = analytic_curvatures(b, c, t)[4]
    scale = np.max(np.abs(lap))
    assert np.max(np.abs(fd_laplacian_of_H(b, c, t) - lap)) / scale < 1e-7


@pytest.mark.parametrize("q,n,tol", [(0.5, 64, 3e-9), (0.8, 64, 3e-9), (1.25, 64, 3e-9), (2.0, 64, 3e-9),
                                     (0.3, 128, 1e-8), (3.0, 128, 1e-8)])
def test_surface_laplacian_of_H(q, n, tol):
    shape, b, c = parametric_spheroid(q, n)
    geo = shape.geometry()
    lap = analytic_curvatures(b, c, spectral.nodes(n))[4]
    got = np.asarray(g.surface_laplacian(geo.H, geo))
    scale = np.max(np.abs(lap))
    assert np.max(np.abs(got - lap)) / scale < tol
    assert abs(got[0] - lap[0]) / scale < tol and abs(got[-1] - lap[-1]) / scale < tol  # poles


def test_surface_laplacian_equal_arclength_nodes():
    q = 2.0
    shape = g.spheroid(q, 128)
    b, c = semi_axes(q)
    geo = shape.geometry()
    lap = analytic_curvatures(b, c, node_angles(shape, b, c))[4]
    got = np.asarray(g.surface_laplacian(geo.H, geo))
    assert np.max(np.abs(got - lap)) / np.max(np.abs(lap)) < 1e-8


# ---------------------------------------------------------------------------
# Spectral convergence
# ---------------------------------------------------------------------------
def _errors(q, n):
    shape, b, c = parametric_spheroid(q, n)
    geo = shape.geometry()
    lap = analytic_curvatures(b, c, spectral.nodes(n))[4]
    e_lap = np.max(np.abs(np.asarray(g.surface_laplacian(geo.H, geo)) - lap)) / np.max(np.abs(lap))
    e_gb = abs(float(g.surface_integral(geo.K, shape, geo)) - 4 * math.pi)
    eq = g.spheroid(q, n)
    k1 = analytic_curvatures(b, c, node_angles(eq, b, c))[0]
    e_k1 = max_err(eq.geometry().k1, k1)
    e_vol = abs(float(eq.volume) - 4 / 3 * math.pi)
    return np.array([e_lap, e_gb, e_k1, e_vol])


@pytest.mark.parametrize("q", [0.5, 2.0])
def test_spectral_convergence(q):
    """Errors of Lap_s H, Gauss-Bonnet, k1 and volume at n = 16, 32, 64: exponential decay."""
    e16, e32, e64 = (_errors(q, n) for n in (16, 32, 64))
    # every error drops by more than an order of magnitude from 16 to 32 and by
    # (at least) three more from 32 to 64, unless at the roundoff floor ...
    assert np.all(e32 < 0.03 * e16), (e16, e32)
    assert np.all((e64 < 1e-3 * e32) | (e64 < 1e-12)), (e32, e64)
    # ... the rate accelerates (exponential, not algebraic, decay) ...
    assert np.all((np.log(e32 / e64) > 1.3 * np.log(e16 / e32)) | (e64 < 1e-12)), (e16, e32, e64)
    # ... and n = 64 is accurate
    assert np.all(e64 < 1e-8), e64


# ---------------------------------------------------------------------------
# Aspect ratio, resampling
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("q", [0.4, 0.9, 1.0, 1.7, 3.0])
def test_aspect_ratio(q):
    shape = g.spheroid(q, 64)
    assert abs(shape.aspect_ratio - q) < 1e-12
    assert abs(g.pole_to_pole_ratio(shape) - q) < 1e-12
    height, diameter = g.extents(shape)
    b, c = semi_axes(q)
    assert abs(height - 2 * c) < 1e-12 and abs(diameter - 2 * b) < 1e-12


def test_extents_between_nodes_against_a_brute_force_search():
    """Extrema that fall between the nodes, on an up-down asymmetric shape with dimpled poles: extents (dense search, then
    Newton on the three extrema together) against a bounded scalar search on the same interpolant
    (spectral.evaluate; 1e-12 in the angle gives ~1e-24 in the value), to round-off."""
    import scipy.optimize

    from jaxves import spectral

    n = 24
    alpha = spectral.nodes(n)
    shape = g.Shape(jnp.asarray(np.sin(alpha) * (1.0 + 0.2 * np.cos(alpha) + 0.1 * np.sin(2.0 * alpha) ** 2)),
                    jnp.asarray(np.cos(alpha) - 0.6 * np.cos(2.0 * alpha) - 0.45 * np.cos(3.0 * alpha)))  # dimpled poles

    def extremum(f, odd, sign):
        def value(a):
            return -sign * float(spectral.evaluate(f, jnp.asarray(a), odd))
        grid = np.linspace(0.0, np.pi, 4001)
        start = grid[np.argmin([value(a) for a in grid[::40]]) * 40]
        found = scipy.optimize.minimize_scalar(value, bounds=(max(0.0, start - 0.1), min(np.pi, start + 0.1)),
                                               method="bounded", options=dict(xatol=1e-12))
        return -sign * found.fun, found.x

    (z_max, a_top), (z_min, a_bottom), (r_max, a_equator) = (extremum(shape.z, False, 1.0),
                                                            extremum(shape.z, False, -1.0),
                                                            extremum(shape.r, True, 1.0))
    for a in (a_top, a_bottom, a_equator):  # none at a node (nor at the dense search's angles): Newton sets them
        assert np.min(np.abs(a - alpha)) > 0.1 * np.pi / n
    height, diameter = g.extents(shape)
    assert float(height) == pytest.approx(z_max - z_min, abs=1e-13)
    assert float(diameter) == pytest.approx(2.0 * r_max, abs=1e-13)


def test_series_matrix_gives_the_cosine_and_sine_coefficients():
    """spectral.series_matrix on sampled trigonometric polynomials returns their coefficients."""
    from jaxves import spectral

    n = 16
    alpha = spectral.nodes(n)
    even = 0.5 + np.cos(2.0 * alpha) - 0.3 * np.cos(5.0 * alpha)
    odd = np.sin(alpha) + 0.25 * np.sin(7.0 * alpha)
    expected_even, expected_odd = np.zeros(n + 1), np.zeros(n + 1)
    expected_even[[0, 2, 5]] = 0.5, 1.0, -0.3
    expected_odd[[1, 7]] = 1.0, 0.25
    np.testing.assert_allclose(spectral.series_matrix(n, False) @ even, expected_even, rtol=0, atol=1e-14)
    np.testing.assert_allclose(spectral.series_matrix(n, True) @ odd, expected_odd, rtol=0, atol=1e-14)


@pytest.mark.parametrize("q", [0.5, 1.5, 2.0])
def test_resample_equal_arclength_and_shape_unchanged(q):
    n = 128
    shape, b, c = parametric_spheroid(q, n)
    s0 = np.asarray(g.arclength(shape))
    assert np.max(np.abs(np.diff(s0) - s0[-1] / n)) > 1e-3  # not equal arclength before
    field = shape.z / c  # = cos t, an even field carried along
    new, new_field = g.resample(shape, field)
    s = np.asarray(g.arclength(new))
    assert np.max(np.abs(np.diff(s) - s[-1] / n)) < 1e-12
    assert abs(s[-1] - s0[-1]) < 1e-13
    r, z = map(np.asarray, new.points())
    assert r[0] == 0.0 and r[-1] == 0.0
    assert np.max(np.abs((r / b) ** 2 + (z / c) ** 2 - 1.0)) < 1e-12
    assert max_err(new_field, z / c) < 1e-12
    area = spheroid_area(b, c)
    assert abs(new.area - area) / area < 1e-11
    assert abs(new.volume - 4 / 3 * math.pi) < 1e-11
    assert abs(new.bending_energy() - shape.bending_energy()) < 1e-10
    t = node_angles(new, b, c)
    assert max_err(new.geometry().H, analytic_curvatures(b, c, t)[2]) < 1e-9


def test_recentre_and_rescale():
    shape, b, c = parametric_spheroid(2.0, 32)
    moved = g.Shape(2.0 * shape.r, 2.0 * shape.z + 0.3)
    assert abs(g.centroid_z(moved) - 0.3) < 1e-13
    fixed = g.rescale_to_unit_volume(g.recentre(moved))
    assert abs(g.centroid_z(fixed)) < 1e-13
    assert abs(fixed.volume - 4 / 3 * math.pi) < 1e-13


# ---------------------------------------------------------------------------
# float64 enforcement
# ---------------------------------------------------------------------------
def test_float32_arrays_rejected():
    r = np.sin(spectral.nodes(16)).astype(np.float32)
    z = np.cos(spectral.nodes(16)).astype(np.float32)
    with pytest.raises(TypeError, match="jax_enable_x64"):
        g.Shape(r, z)
    with pytest.raises(TypeError, match="float64"):
        g.Shape(jnp.asarray(r), jnp.asarray(z))


def test_without_x64_rejected_with_hint():
    code = textwrap.dedent(
        """
        import jax, numpy as np
        assert not jax.config.jax_enable_x64
        import jaxves
        from jaxves import shapes
        for f in (lambda: jaxves.sphere(16), lambda: jaxves.spheroid(2.0, 16),
                  lambda: jaxves.Shape(np.zeros(17), np.zeros(17)),
                  lambda: shapes.stress_free_shape(0.9)):
            try:
                f()
            except TypeError as e:
                print("TYPEERROR", e)
            else:
                print("NO ERROR")
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env=env, cwd=REPO)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith(("TYPEERROR", "NO ERROR"))]
    assert len(lines) == 4, out.stdout
    for ln in lines:
        assert ln.startswith("TYPEERROR") and X64_HINT in ln, ln


@pytest.mark.parametrize("n", [32, 64, 128])
def test_spectral_derivatives_against_analytic(n):
    """spectral.derivative (a dense matrix up to MATRIX_DERIVATIVE_MAX_N = 64, the FFT above) of an even
    and an odd analytic field against their exact derivatives: round-off, O(n^order eps) (measured for
    order 2: 1.6e-13 at n = 64 with the matrix, 4e-13 at n = 128 with the FFT; bound 20 eps n^order);
    and both paths against each other at n = 64."""
    a = spectral.nodes(n)
    even = np.exp(np.cos(2 * a))
    exact_even = (-2 * np.sin(2 * a) * even, (4 * np.sin(2 * a) ** 2 - 4 * np.cos(2 * a)) * even)
    odd = np.sin(a) * np.exp(np.cos(a))
    exact_odd = ((np.cos(a) - np.sin(a) ** 2) * np.exp(np.cos(a)),
                 (-3 * np.sin(a) * np.cos(a) - np.sin(a) + np.sin(a) ** 3) * np.exp(np.cos(a)))
    for f, is_odd, exact in ((even, False, exact_even), (odd, True, exact_odd)):
        for order in (1, 2):
            got = np.asarray(spectral.derivative(jnp.asarray(f), is_odd, order))
            bound = 20 * np.finfo(float).eps * n**order
            assert max_err(got, exact[order - 1]) / np.max(np.abs(exact[order - 1])) < bound, (n, is_odd, order)
    if n == spectral.MATRIX_DERIVATIVE_MAX_N:
        k = jnp.arange(n + 1)
        fft = jnp.fft.irfft(spectral._coefficients(jnp.asarray(even), False) * (1j * k) ** 2, n=2 * n)[: n + 1]
        assert max_err(spectral.derivative(jnp.asarray(even), False, 2), fft) < 1e-12 * float(jnp.max(jnp.abs(fft)))


def test_interpolant_off_the_nodes_against_analytic_fields():
    """spectral.evaluate (value and derivatives 1-3) and spectral.cumulative_integral between the nodes, on
    an even and an odd analytic field, against the exact values (spectral accuracy at n = 48: the fields'
    coefficients fall as I_k(1) ~ 1/(2^k k!), round-off long before k = 48; bound 50 eps n^order); a stack
    of fields (..., n+1) is evaluated row by row, to round-off."""
    n = 48
    a = spectral.nodes(n)
    t = np.linspace(0.01, np.pi - 0.01, 37)  # between and beyond the nodes
    even, odd = jnp.asarray(np.exp(np.cos(a))), jnp.asarray(np.sin(a) * np.exp(np.cos(a)))
    c, s, e = np.cos(t), np.sin(t), np.exp(np.cos(t))
    exact_even = (e, -s * e, (s**2 - c) * e, (3 * s * c + s - s**3) * e)
    exact_odd = (s * e, (c - s**2) * e, (-3 * s * c - s + s**3) * e,
                 (-c - 3 * c**2 + 4 * s**2 + 6 * s**2 * c - s**4) * e)
    for f, is_odd, exact in ((even, False, exact_even), (odd, True, exact_odd)):
        for order in range(4):
            got = np.asarray(spectral.evaluate(f, jnp.asarray(t), is_odd, order))
            bound = 50 * np.finfo(float).eps * max(n**order, 1) * np.max(np.abs(exact[order]))
            assert max_err(got, exact[order]) < bound, (is_odd, order)
    # int_0^t e^{cos} sin = e - e^{cos t}; int_0^t of the even field by the trapezoid-free identity below
    got_odd = np.asarray(spectral.cumulative_integral(odd, jnp.asarray(t), True))
    assert max_err(got_odd, np.e - e) < 1e-14
    fine = np.linspace(0.0, t[-1], 20001)
    brute = np.concatenate([[0.0], np.cumsum(0.5 * (np.exp(np.cos(fine[1:])) + np.exp(np.cos(fine[:-1])))
                                             * np.diff(fine))])
    got_even = np.asarray(spectral.cumulative_integral(even, jnp.asarray(fine[-1]), False))
    assert abs(float(got_even) - brute[-1]) < 1e-8  # the trapezoid rule's own error: ~ h^2 / 12 ~ 2e-9
    rows = jnp.stack([even, 2.0 * even, even**2])[None]  # (1, 3, n + 1)
    stacked = np.asarray(spectral.evaluate(rows, jnp.asarray(t), False, 1))
    assert stacked.shape == (1, 3, t.size)
    for i in range(3):
        single = spectral.evaluate(rows[0, i], jnp.asarray(t), False, 1)
        assert max_err(stacked[0, i], single) < 1e-15 * n * float(jnp.max(jnp.abs(rows[0, i])))
    assert np.shape(spectral.cumulative_integral(rows, jnp.asarray(1.0), False)) == (1, 3)
