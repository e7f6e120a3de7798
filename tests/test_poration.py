"""Electroporation (jaxves.Poration) against an independent rigid-sphere reference, its order in dt,
the no-pores limit, gradients and bad input."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxves
from jaxves import poration, pulses, units

import sphere_poration

#: a rigid cell in saline (Krassowska & Filev 2007-like): a = 50 um, sigma_e = 1.2 S/m, sigma_i = 0.3 S/m,
#: E0 = 0.4 kV/cm, so 1.5 E0 a = 3 V without pores; t_c = a C_m / sigma_e = 0.42 us
CELL = units.DimensionalSetup(a=50e-6, mu_e=1e-3, sigma_e=1.2, sigma_i=0.3, eps_e=80.0, eps_i=80.0, C_m=1e-2,
                              kappa_b=1e-19, E0=4e4)


def _rigid(setup):
    """Physics of a rigid sphere with pores: beta = 0 (the Maxwell stress does not move it) and chi = 1
    (the setup's chi, 3e-10, would leave the sphere's shape modes undamped against round-off)."""
    values = setup.to_physics(0.9999)
    values.update(beta=0.0, chi=1.0)
    return jaxves.Physics(**values, poration=jaxves.Poration(setup))


def _sphere_run(dt, n=16, t_end=10.0, ts=None):
    """(physics, ts, pole TMP, ln N/N0 frames, Solution) of the rigid cell under a DC field."""
    physics = _rigid(CELL)
    ts = np.linspace(0.0, t_end, 41) if ts is None else ts
    sol = jaxves.solve(jaxves.sphere(n), physics, pulses.dc(), t_end, jaxves.Numerics(n=n, dt=dt),
                       jaxves.SaveAt(ts=ts, frames=ts))
    return physics, ts, np.asarray(sol.ys["tmp_pole"]), np.asarray(sol.frames["log_pores"]), sol


def test_rigid_sphere_porates_like_the_independent_reference():
    """Pole TMP and ln(N/N0) along the sphere against the Legendre-space Radau reference
    (tests/sphere_poration.py), to t = 10 t_c (4.2 us); and the published picture of a porating
    cell (DeBruin & Krassowska 1999; Krassowska & Filev 2007): the pole TMP peaks above 1.15 V,
    then sits near 1 V instead of 1.5 E0 a = 3 V; pores open first and densest at the poles.
    Measured at n = 32 (and 48 alike): errors 1.1e-4 (TMP) and 6.2e-3 (ln N) at dt = 0.01, second
    order in dt (below); n = 16 drifts to 4.6e-4 in the TMP by t = 10 (the steep pore profile).
    The bounds are 3x the measured errors."""
    physics, ts, tmp, log_pores, _ = _sphere_run(0.01, n=32)
    por = physics.poration
    _, v_ref, l_ref = sphere_poration.solve(0.25, float(por.rate), float(por.v_ep), float(por.q),
                                            float(por.pore_conductance), 0.0, ts[-1], np.asarray(jaxves.sphere(32).z),
                                            ts=ts)
    assert np.max(np.abs(tmp - v_ref[:, 0])) < 3.5e-4
    assert np.max(np.abs(log_pores - l_ref)) < 2e-2
    volts = tmp * por.volts
    assert volts.max() > 1.15 and 0.95 < volts[-1] < 1.1
    assert np.all(np.diff(log_pores[-1][:17]) < 0)  # densest at the pole, falling towards the equator
    onset = [ts[np.argmax(log_pores[:, k] > 1.0)] for k in (0, 8)]  # the pole opens before 45 degrees
    assert onset[0] < onset[1]


@pytest.mark.slow
def test_poration_is_second_order_in_dt():
    """The pole TMP and ln N at dt = 0.02 and 0.01 against dt = 0.005: error ratios near 4."""
    runs = [_sphere_run(dt, t_end=6.0)[2:4] for dt in (0.02, 0.01, 0.005)]
    for k in (0, 1):
        errors = [np.max(np.abs(runs[i][k] - runs[2][k])) for i in (0, 1)]
        assert errors[0] / errors[1] > 4.0, errors  # 5 at order 2 (errors against dt/4: (16 - 1)/(4 - 1)), 3 at order 1


def test_without_pores_near_threshold_the_run_is_the_unporated_run():
    """A deforming vesicle (sigma_e = 1e-4 S/m, E0 = 0.1 kV/cm: pole TMP below 0.15 V) with poration
    on gives the same aspect ratio as without (the issue's criterion: to 1e-8): the pores' conductance
    after every step stays below poration.COUPLING_FLOOR, so the Newton coupling is never taken and the
    charging is the resting program, equal to round-off (1e-14). A test on the BDF history sum
    (1.5 N/N0 on SBDF2 steps) instead of the density coupled every step: 2.8e-13 here, 1.25x the cost."""
    setup = units.seed_typical(sigma_e=1e-4, E0=1e4).replace(kappa_b=1e-17)
    base = jaxves.Physics(**setup.to_physics(0.9))
    porated = jaxves.Physics(**setup.to_physics(0.9), poration=jaxves.Poration(setup))
    ts = np.linspace(0, 6.0, 13)
    runs = [jaxves.solve(jaxves.initial_shape(0.9, 16), p, pulses.unipolar(4.0), 6.0, jaxves.Numerics(n=16, dt=0.05),
                         jaxves.SaveAt(ts=ts, frames=ts)) for p in (base, porated)]
    np.testing.assert_allclose(runs[1].ys["aspect_ratio"], runs[0].ys["aspect_ratio"], atol=1e-14, rtol=0)
    assert 0 < float(np.max(runs[1].frames["log_pores"])) < 1e-3  # the density itself is still integrated


def _pore_fraction_of_width():
    """pore fraction at t = 5 of a rigid sphere after UP(width), as a function of width (n = 12)."""
    physics = _rigid(CELL)
    numerics = jaxves.Numerics(n=12, dt=0.05, switch_window=0.0)
    shape = jaxves.sphere(12)
    n_steps = jaxves.plan_steps(pulses.unipolar(4.0), 5.0, numerics, cover=[pulses.unipolar(3.5), pulses.unipolar(4.5)])

    def fraction(width):
        sol = jaxves.solve(shape, physics, pulses.unipolar(width), 5.0, numerics, n_steps=n_steps)
        return sol.ys["pore_fraction"][-1]

    return fraction


def _central_difference(f, x, h=1e-4):
    return float((f(x + h) - f(x - h)) / (2 * h))


@pytest.mark.slow  # ~50 s of compile, like the reverse-mode check below
def test_forward_derivative_of_the_porated_area_with_respect_to_the_pulse_width():
    """d(pore fraction at t_end)/d(width) through jax.jacfwd against central differences (the
    reverse-mode check, 40 s of compile, is in the slow suite)."""
    fraction = _pore_fraction_of_width()
    derivative = float(jax.jacfwd(fraction)(jnp.asarray(4.0)))
    assert abs(derivative) > 0 and derivative == pytest.approx(_central_difference(fraction, 4.0), rel=1e-5)


@pytest.mark.slow
def test_gradient_of_the_porated_area_with_respect_to_the_pulse_width():
    """The same derivative through jax.grad (checkpointed reverse mode through the Newton iterations)."""
    fraction = _pore_fraction_of_width()
    grad = float(jax.grad(fraction)(jnp.asarray(4.0)))
    assert abs(grad) > 0 and grad == pytest.approx(_central_difference(fraction, 4.0), rel=1e-5)


def test_bad_poration_input_is_refused_naming_the_parameter():
    with pytest.raises(ValueError, match="V_ep"):
        jaxves.Poration(CELL, V_ep=0.0)
    with pytest.raises(ValueError, match="alpha"):
        jaxves.Poration(CELL, alpha=-1.0)
    with pytest.raises(ValueError, match="N0"):
        jaxves.Poration(CELL, N0=float("nan"))
    with pytest.raises(TypeError, match="DimensionalSetup"):
        jaxves.Poration(None)
    with pytest.raises(TypeError, match="poration"):
        jaxves.Physics(poration="yes")
    physics = _rigid(CELL)
    with pytest.raises(ValueError, match="time-resolved"):
        jaxves.solve(jaxves.sphere(12), physics, pulses.ac(100.0), 1.0, jaxves.Numerics(n=12, field_model="averaged"))
    assert jaxves.fieldmodel.choose(jaxves.sphere(12), physics, pulses.ac(1e4), 1.0, jaxves.Numerics(n=12)) == "resolved"


def test_defaults_are_the_literature_values_and_scale_to_the_setup():
    por = jaxves.Poration(CELL)
    assert poration.DEFAULTS["V_ep"][0] == 0.258 and poration.DEFAULTS["N0"][0] == 1.5e9
    assert float(por.v_ep) == pytest.approx(0.258 / (4e4 * 50e-6))
    assert float(por.rate) == pytest.approx(1e9 * CELL.t_c / 1.5e9)
    sigma_p = (0.3 - 1.2) / np.log(0.25)
    g_pore = sigma_p * np.pi * 0.51e-9**2 / (5e-9 + np.pi / 2 * 0.51e-9)
    assert float(por.pore_conductance) == pytest.approx(1.5e9 * g_pore * 50e-6 / 1.2)


def test_simulate_records_pores_for_files_figures_and_design_objectives(tmp_path):
    """simulate keeps N0 in the metadata; the NetCDF file round-trips log_pores and the pore scalars;
    save_all draws the pore figure; the design objectives bound the true maxima from above."""
    from jaxves import design, io, plot

    physics = _rigid(CELL)
    res = jaxves.simulate(jaxves.sphere(12), physics, pulses.unipolar(4.0), 6.0, jaxves.Numerics(n=12, dt=0.05),
                          save_every=0.5)
    assert res.metadata["poration"]["resting_density"] == 1.5e9
    assert float(np.max(res.log_pores)) > 5 and float(np.max(res.pore_fraction)) > 1e-6
    path = io.save(res, str(tmp_path / "cell.nc"), physics=physics, numerics=jaxves.Numerics(n=12, dt=0.05),
                   pulse=pulses.unipolar(4.0), dimensional=CELL)
    loaded, info = io.load(path)
    np.testing.assert_array_equal(loaded.log_pores, res.log_pores)
    np.testing.assert_array_equal(loaded.pore_current, res.pore_current)
    import xarray as xr

    ds = xr.load_dataset(path)  # laboratory units: pores per m^2, volts, amperes
    assert ds.pore_density.attrs["units"] == "m-2" and ds.pore_density.dims == ("frame_t", "node")
    np.testing.assert_allclose(ds.pore_density.values, 1.5e9 * np.exp(res.log_pores), rtol=1e-15)
    np.testing.assert_allclose(ds.pore_current_si.values, res.pore_current * CELL.sigma_e * CELL.E0 * CELL.a**2,
                               rtol=1e-15)
    np.testing.assert_allclose(ds.tmp_pole_si.values, res.tmp_pole * CELL.E0 * CELL.a, rtol=1e-15)
    files = plot.save_all(res, str(tmp_path), "cell", animation=False, dimensional=CELL)
    assert "pores" in files
    exp = design.experiment(physics, pulses.unipolar(4.0), 6.0, jaxves.Numerics(n=12, dt=0.05), shape=jaxves.sphere(12))
    out = exp.run(physics, pulses.unipolar(4.0))
    true_fraction = float(np.max(np.asarray(out.scalars["pore_fraction"])))
    assert true_fraction <= float(design.peak_pore_fraction(out)) <= true_fraction + 1e-4 * np.log(out.dt.size)
    true_density = float(np.max(np.asarray(out.frames["log_pores"])))
    assert true_density <= float(design.peak_pore_density(out)) <= true_density + 0.1 * np.log(out.frames["log_pores"].size)
