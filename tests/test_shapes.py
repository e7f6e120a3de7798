"""Stress-free shapes: convergence, constraints, minimality, seed values, gradients, input checks."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference

import jaxves
from jaxves import geometry as g
from jaxves import shapes


# The seed's quoted energies (paper.json, stress_free_energy_over_8pi_kappa).
SEED = {(0.95, "prolate"): 1.0959, (0.95, "oblate"): 1.1068, (0.9, "prolate"): 1.1913, (0.9, "oblate"): 1.2217}
CASES = [(0.95, "prolate"), (0.95, "oblate"), (0.9, "prolate"), (0.9, "oblate")]


@pytest.fixture(scope="module")
def solutions():
    """Default solve (n = 64, M = 16) and shape for the four seed cases."""
    return {(nu, br): (shapes.solve_stress_free(nu, br), shapes.stress_free_shape(nu, br)) for nu, br in CASES}


def test_seed_reference_values_match_paper_json():
    ref = reference.load()["stress_free_energy_over_8pi_kappa"]
    for (nu, br), value in SEED.items():
        assert ref[f"nu={nu:.2f}"][br] == value


# ---------------------------------------------------------------------------
# Convergence and comparison with the seed
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("nu,branch", CASES)
def test_energy_self_converged(solutions, nu, branch):
    sol, shape = solutions[(nu, branch)]
    e = float(sol.energy)
    fine = float(shapes.stress_free_energy(nu, branch, modes=32))  # twice the modes, finer quadrature
    assert abs(e - fine) < 1e-11  # >= 10 significant digits
    # the sampled 65-node Shape carries the same energy (independent spectral geometry)
    assert abs(float(shape.bending_energy()) - e) < 1e-11
    shape128 = shapes.stress_free_shape(nu, branch, n=128)
    assert abs(float(shape128.bending_energy()) - e) < 1e-11


@pytest.mark.parametrize("nu,branch", CASES)
def test_energy_against_seed(solutions, nu, branch):
    """A converged minimiser lies below (or within 1e-4 of) the seed's quoted energy."""
    e = float(solutions[(nu, branch)][0].energy)
    seed = SEED[(nu, branch)]
    assert e <= seed + 1e-4
    assert seed - e < 5e-3  # same stationary shape, not some other branch
    print(f"nu={nu} {branch}: E = {e:.10f}, seed {seed}, difference {e - seed:+.2e}")


def test_independent_prolate_value(solutions):
    """An independent minimisation puts nu = 0.9 prolate near 1.1896 (below the seed's 1.1913)."""
    e = float(solutions[(0.9, "prolate")][0].energy)
    assert abs(e - 1.1896) < 1e-4
    assert e < SEED[(0.9, "prolate")]


def test_prolate_oblate_energy_crossing():
    """The branches cross between nu = 0.65 and 0.66 (Seifert et al. 1991: 0.652)."""
    e = {(nu, br): float(shapes.stress_free_energy(nu, br)) for nu in (0.65, 0.66) for br in shapes.BRANCHES}
    assert e[(0.65, "oblate")] < e[(0.65, "prolate")]
    assert e[(0.66, "prolate")] < e[(0.66, "oblate")]


# ---------------------------------------------------------------------------
# Constraints, normalisation, symmetry, branch
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("nu,branch", CASES)
def test_constraints_and_normalisation(solutions, nu, branch):
    sol, shape = solutions[(nu, branch)]
    assert isinstance(shape, jaxves.Shape) and shape.n == 64
    assert abs(float(sol.reduced_volume) - nu) < 1e-13
    assert abs(float(shape.reduced_volume) - nu) < 1e-12
    assert abs(float(shape.volume) - 4.0 * math.pi / 3.0) < 1e-12  # equivalent radius 1
    assert abs(float(g.centroid_z(shape))) < 1e-13
    r, z = map(np.asarray, shape.points())
    assert r[0] == 0.0 and r[-1] == 0.0 and np.all(r[1:-1] > 0)
    assert z[0] > 0 > z[-1]  # north pole up
    assert z[32] == 0.0  # equator at z = 0
    assert g.is_symmetric(shape, tol=1e-15)
    s = np.asarray(g.arclength(shape))
    assert np.max(np.abs(np.diff(s) - s[-1] / 64)) < 1e-12  # equal arclength nodes
    assert float(sol.residual) < 1e-13 and bool(sol.converged)


@pytest.mark.parametrize("nu,branch", CASES)
def test_branch_aspect_ratio(solutions, nu, branch):
    shape = solutions[(nu, branch)][1]
    ar = float(shape.aspect_ratio)
    assert (ar > 1.0) if branch == "prolate" else (ar < 1.0)


def test_oblate_discocyte_by_continuation():
    """nu = 0.6 oblate (reached by continuation in nu): a dimpled discocyte."""
    shape = shapes.stress_free_shape(0.6, "oblate")
    assert abs(float(shape.reduced_volume) - 0.6) < 1e-12
    assert float(g.pole_to_pole_ratio(shape)) < float(shape.aspect_ratio) < 1.0  # poles dimpled inwards
    assert float(g.geometry(shape).k1[0]) < 0  # concave pole


# ---------------------------------------------------------------------------
# Local minimality
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("nu,branch", CASES)
def test_local_minimum_in_coefficients(solutions, nu, branch):
    """Random feasible perturbations of the tangent-angle coefficients raise the energy."""
    sol = solutions[(nu, branch)][0]
    m = sol.coefficients.shape[0]
    model = shapes._Model(m, shapes._default_quadrature(m))
    energy = jax.jit(lambda c: model.energy(c))
    reduced_volume = jax.jit(lambda c: model.reduced_volume(c))
    c0 = np.asarray(sol.coefficients)
    grad_nu = np.asarray(jax.grad(reduced_volume)(jnp.asarray(c0)))
    rng = np.random.default_rng(0)
    assert float(sol.min_curvature) > 0.1
    for _ in range(6):
        d = rng.standard_normal(m) / (1.0 + np.arange(m)) ** 2
        d -= d @ grad_nu / (grad_nu @ grad_nu) * grad_nu
        d /= np.linalg.norm(d)
        gains = []
        for eps in (1e-3, 2e-3):
            c = jnp.asarray(c0 + eps * d)
            for _ in range(6):  # back onto nu(c) = nu along grad nu
                c = c - (reduced_volume(c) - nu) / (grad_nu @ grad_nu) * grad_nu
            assert abs(float(reduced_volume(c)) - nu) < 1e-14
            gains.append(float(energy(c) - sol.energy))
        assert gains[0] > 0 and gains[1] > 0
        assert 3.5 < gains[1] / gains[0] < 4.5  # quadratic: a genuine minimum, not noise


@jax.jit
def _perturbed_nu_energy(r, z, f):
    """Reduced volume and energy of the shape (r, z) displaced by f along its outward normal."""
    shape = g.Shape(r, z)
    geo = shape.geometry()
    moved = g.Shape(r + f * geo.n_r, z + f * geo.n_z)
    return moved.reduced_volume, moved.bending_energy()


@pytest.mark.parametrize("nu,branch", [(0.9, "prolate"), (0.9, "oblate")])
def test_local_minimum_in_shape_space(solutions, nu, branch):
    """Normal perturbations of the sampled shape, up-down asymmetric ones included, at fixed
    reduced volume, raise the (scale-invariant) energy quadratically."""
    shape = solutions[(nu, branch)][1]
    e0 = float(shape.bending_energy())
    alpha = jnp.asarray(g.spectral.nodes(shape.n))
    nu_of = lambda f: _perturbed_nu_energy(shape.r, shape.z, f)[0]
    dnu = jax.jit(jax.grad(nu_of))
    for k in (2, 3, 4, 5, 6):
        corr = jnp.cos((4 if k == 2 else 2) * alpha)  # a second mode restores nu
        gains = []
        for eps in (1e-3, 2e-3):
            t = 0.0
            for _ in range(6):  # Newton on t: nu(eps cos(k alpha) + t corr) = nu
                f = eps * jnp.cos(k * alpha) + t * corr
                t = t - float(nu_of(f) - nu) / float(dnu(f) @ corr)
            f = eps * jnp.cos(k * alpha) + t * corr
            nu_f, e_f = _perturbed_nu_energy(shape.r, shape.z, f)
            assert abs(float(nu_f) - nu) < 1e-13
            gains.append(float(e_f) - e0)
        assert gains[0] > 1e-8, (k, gains)
        assert 3.5 < gains[1] / gains[0] < 4.5, (k, gains)


# ---------------------------------------------------------------------------
# Differentiability
# ---------------------------------------------------------------------------
def _energy_and_pole_height(nu):
    sol = shapes.solve_stress_free(nu, "prolate")
    return jnp.stack([sol.energy, shapes.solution_shape(sol, 64).z[0]])


def test_gradient_wrt_nu_under_jit():
    """jax.grad (under jit) of the minimal energy and of the shape's pole height:
    implicit differentiation through the Newton solve, against central differences."""
    nu, h = 0.9, 1e-5
    values = jax.jit(_energy_and_pole_height)(nu)
    grad = jax.jit(jax.grad(lambda v, w: _energy_and_pole_height(v) @ w))
    derivs = np.array([float(grad(nu, jnp.asarray(w))) for w in ([1.0, 0.0], [0.0, 1.0])])
    assert np.all(np.isfinite(derivs))
    plus, minus = (np.asarray(_energy_and_pole_height(v)) for v in (nu + h, nu - h))
    fd = (plus - minus) / (2 * h)
    assert np.all(np.abs(derivs - fd) < 1e-7 * np.abs(derivs)), (derivs, fd)
    sol = shapes.solve_stress_free(nu)
    assert abs(float(values[0]) - float(sol.energy)) < 1e-14
    # envelope theorem: dE*/dnu is the Lagrange multiplier
    assert abs(derivs[0] - float(sol.multiplier)) < 1e-12
    assert derivs[0] < 0  # deflating costs bending energy


@pytest.mark.parametrize("branch", ["prolate", "oblate"])
def test_numpy_solve_and_continuation_find_the_same_minimiser(branch):
    """A concrete nu >= 0.75 is solved in numpy by Newton from the spheroid (no continuation loop), a traced
    one in JAX through the continuation: the same coefficients, multiplier and curvature diagnostic to
    round-off of the Newton solve (tol 1e-13), at both ends of that range."""
    m, q = shapes._sizes(32, None)
    for nu in (0.76, 0.999):
        direct, continued = (shapes._solver(m, q, branch, 1e-13, flag)(nu) for flag in (False, True))
        assert bool(direct.converged) and int(direct.num_steps) <= 8
        assert float(direct.residual) < 1e-14
        np.testing.assert_allclose(direct.coefficients, continued.coefficients, rtol=0, atol=1e-13)
        assert float(direct.multiplier) == pytest.approx(float(continued.multiplier), rel=1e-12)
        assert float(direct.min_curvature) == pytest.approx(float(continued.min_curvature), rel=1e-12)


@pytest.mark.parametrize("modes", [12, 40])
def test_closed_form_gradients_and_their_jacobian_against_autodiff(modes):
    """The numpy solve's gradients (the adjoint of the quadrature written out) and its KKT Jacobian (their
    complex steps) equal JAX's reverse- and forward-mode derivatives of the same quadrature, at an
    arbitrary prolate-like point, to round-off (1e-13 relative to the largest entry)."""
    m, q = shapes._sizes(64, modes)
    model = shapes._Model(m, q)
    c = np.random.default_rng(modes).normal(scale=0.05, size=m)
    c[0] = 0.3
    for closed, auto in zip(model.gradients_closed_form(c), model.gradients(jnp.asarray(c))):
        np.testing.assert_allclose(closed, auto, rtol=0, atol=1e-13 * max(1.0, float(np.abs(auto).max())))
    y = np.append(c, 0.7)
    auto = np.asarray(jax.jacfwd(model.kkt)(jnp.asarray(y), 0.9))
    np.testing.assert_allclose(shapes._kkt_jacobian(model, y, 0.9), auto, rtol=0, atol=1e-13 * np.abs(auto).max())


def test_concrete_stress_free_shape_compiles_nothing(caplog):
    """stress_free_shape at a concrete nu >= 0.75 runs in numpy (no XLA compile: a fresh process saved the
    ~1.2 s of the JAX solve's trace and compile, benchmarks/results/speed.md) and gives the shape of the
    jitted, traced-nu path (continuation, optimistix, the jitted sampler) to 1e-13."""
    import logging

    jax.clear_caches()
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level(logging.WARNING, logger="jax"):
            host = shapes.stress_free_shape(0.9, "prolate", n=32)
    finally:
        jax.config.update("jax_log_compiles", False)
    assert not [r for r in caplog.records if r.getMessage().startswith("Compiling")]
    traced = jax.jit(lambda nu: shapes.stress_free_shape(nu, "prolate", n=32))(0.9)
    np.testing.assert_allclose(host.r, traced.r, rtol=0, atol=1e-13)
    np.testing.assert_allclose(host.z, traced.z, rtol=0, atol=1e-13)


def test_multiplier_is_energy_derivative_oblate():
    """dE*/dnu = lambda on the oblate branch too (central differences; jax.grad is the multiplier, above)."""
    h = 1e-5
    fd = (float(shapes.stress_free_energy(0.9 + h, "oblate")) - float(shapes.stress_free_energy(0.9 - h, "oblate"))) / (2 * h)
    assert abs(float(shapes.solve_stress_free(0.9, "oblate").multiplier) - fd) < 1e-8


# ---------------------------------------------------------------------------
# Table and inputs
# ---------------------------------------------------------------------------
def test_branch_table():
    tab = shapes.branch_table([0.8, 0.9, 0.95], "oblate")
    assert tab["energy"].shape == (3,) and np.all(np.diff(tab["energy"]) < 0)
    assert np.all(tab["aspect_ratio"] < 1) and np.all(np.diff(tab["aspect_ratio"]) > 0)
    assert np.all(tab["dE_dnu"] < 0)
    assert abs(tab["energy"][1] - float(shapes.stress_free_energy(0.9, "oblate"))) < 1e-15


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(nu=0.0), r"nu = 0.0 is outside the valid range \(0, 1\)"),
        (dict(nu=1.0), r"nu = 1.0 is outside the valid range \(0, 1\)"),
        (dict(nu=1.3), r"nu .*outside the valid range"),
        (dict(nu=-0.2), r"nu .*outside the valid range"),
        (dict(nu=float("nan")), r"nu must be finite"),
        (dict(nu=float("inf")), r"nu must be finite"),
        (dict(nu=0.5), r"nu = 0.5 is outside the supported range \[0.55, 0.99999\] of the prolate branch"),
        (dict(nu=0.45, branch="oblate"), r"supported range \[0.52, 0.99999\] of the oblate branch.*stomatocytes"),
        (dict(nu=0.999999), r"supported range"),
        (dict(nu=np.array([0.9, 0.8])), r"nu must be a scalar"),
        (dict(nu=0.9, branch="stomatocyte"), r"branch = 'stomatocyte' is not one of \('prolate', 'oblate'\)"),
        (dict(nu=0.9, n=12), r"n = 12 must be an integer multiple of 4 and >= 16"),
        (dict(nu=0.9, n=30), r"n = 30 must be an integer multiple of 4"),
        (dict(nu=0.9, n=64.0), r"n = 64.0 must be an integer"),
        (dict(nu=0.9, modes=1), r"modes = 1 must be an integer in \[2, 256\]"),
        (dict(nu=0.9, tol=0.0), r"tol = 0.0 must be a finite number"),
        (dict(nu=0.9, tol=float("nan")), r"tol = nan must be a finite number"),
    ],
)
def test_bad_inputs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        shapes.stress_free_shape(**kwargs)


def test_bad_inputs_energy_and_table():
    with pytest.raises(ValueError, match="branch"):
        shapes.stress_free_energy(0.9, "banana")
    with pytest.raises(ValueError, match="nu = 0.3"):
        shapes.branch_table([0.9, 0.3], "prolate")


def test_float32_nu_rejected():
    with pytest.raises(TypeError, match="float64"):
        shapes.stress_free_shape(np.float32(0.9))


def test_newton_failure_raises_runtime_error_with_residual(monkeypatch):
    """A solve that did not converge (simulated: same compiled solver, result marked as failed)."""
    import equinox as eqx

    real = shapes._solver

    def failing(*args):
        solve = real(*args)
        return lambda nu: eqx.tree_at(lambda s: (s.converged, s.residual), solve(nu),
                                      (jnp.asarray(False), jnp.asarray(3.2e-5)))

    monkeypatch.setattr(shapes, "_solver", failing)
    with pytest.raises(RuntimeError, match=r"did not converge for nu = 0.9, branch = 'prolate': KKT residual 3.200e-05"):
        shapes.stress_free_shape(0.9)


def test_non_minimum_raises_runtime_error(monkeypatch):
    import equinox as eqx

    real = shapes._solver
    monkeypatch.setattr(shapes, "_solver", lambda *a: (lambda nu: eqx.tree_at(
        lambda s: s.min_curvature, real(*a)(nu), jnp.asarray(-1.0))))
    with pytest.raises(RuntimeError, match="not a local minimum"):
        shapes.stress_free_energy(0.9)
    monkeypatch.setattr(shapes, "_solver", lambda *a: (lambda nu: eqx.tree_at(
        lambda s: s.lead_coefficient, real(*a)(nu), jnp.asarray(-0.3))))
    with pytest.raises(RuntimeError, match="off the prolate branch"):
        shapes.stress_free_energy(0.9)


@pytest.mark.parametrize("q", [16, 256])
def test_half_quadrature_integrates_polynomials_exactly(q):
    """shapes._half_quadrature: Gauss-Legendre weights on [0, 1/2] and the cumulative-integral matrix C,
    exact for polynomials of degree < q: int_0^sigma x^k with x = 4 s - 1 in [-1, 1] (closed form), to
    round-off (q = 256: the quadrature the spheroid's start uses; measured 8.5e-16, bound 4 q eps = 2.3e-13)."""
    from jaxves.shapes import _half_quadrature

    sigma, w, cumulative = _half_quadrature(q)
    x = 4.0 * sigma - 1.0
    for k in (0, 1, 7, q - 1):
        exact = (x ** (k + 1) - (-1.0) ** (k + 1)) / (4.0 * (k + 1))
        np.testing.assert_allclose(cumulative @ x**k, exact, rtol=0, atol=4 * q * np.finfo(float).eps)
        assert float(np.sum(w * x**k)) == pytest.approx((1.0 - (-1.0) ** (k + 1)) / (4.0 * (k + 1)), abs=1e-14)
