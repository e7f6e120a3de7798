"""Smooth waveforms (AC, exponential decay, sampled traces) and drives: values, the charging of a
sphere against closed forms (Schwan's law for an AC and a decaying field), second order in dt
without restarts inside a waveform, derivatives, and bad input."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxves
from jaxves import pulses, waveforms

SIGMA_R = 1.0
T_M = 0.5 + 1.0 / SIGMA_R  # membrane charging time of a sphere (Schwan)


def test_waveform_values_and_c1_interpolation():
    np.testing.assert_allclose(pulses.ac(0.25, phase=0.3).amplitude(1.0), np.sin(2 * np.pi * 0.25 + 0.3), atol=1e-15)
    np.testing.assert_allclose(pulses.exponential(2.0, 3.0).amplitude(1.0), 3.0 * np.exp(-0.5), atol=1e-15)
    burst = pulses.ac(0.5, width=3.0)
    assert burst.n_segments == 2 and float(burst.amplitude(3.5)) == 0.0
    offset = pulses.dc() * 0.5 + waveforms.Sine(1.0)
    np.testing.assert_allclose(offset.amplitude(0.125), 0.5 + np.sin(np.pi / 4), atol=1e-15)
    # centred slopes are exact for a parabola on any grid: the spline reproduces it on inner intervals
    t = np.array([0.0, 0.3, 1.0, 1.2, 2.0, 3.1])
    trace = pulses.waveform(t, t**2 - t)
    x = np.linspace(0.3, 2.0, 37)
    np.testing.assert_allclose(trace.amplitude(x), x**2 - x, atol=1e-14)
    # C1: one-sided derivatives agree at a knot
    f = waveforms.Sampled(t, np.sin(3 * t)).value
    left, right = jax.grad(f)(1.2 - 1e-9), jax.grad(f)(1.2 + 1e-9)
    assert abs(float(left - right)) < 1e-6


def _sphere_tmp(pulse, t_end, dt, ts):
    """TMP at the north pole of a sphere at rest (beta = 0) under the pulse, at the times ts."""
    physics = jaxves.Physics(nu=0.99, chi=1.0, beta=0.0, sigma_r=SIGMA_R)
    numerics = jaxves.Numerics(n=16, dt=dt, steps_per_scale=4)  # dt, not the waveform, sets the step
    sol = jaxves.solve(jaxves.sphere(16), physics, pulse, t_end, numerics, jaxves.SaveAt(ts=ts))
    return np.asarray(sol.ys["tmp_pole"])


@pytest.mark.parametrize("case", ["ac", "exponential"])
def test_sphere_charging_matches_schwan_closed_forms(case):
    """t_m dphi/dt + phi = 1.5 e(t) at the pole: for e = sin(w t),
    phi = 1.5 [sin wt - w t_m cos wt + w t_m exp(-t/t_m)] / (1 + (w t_m)^2); for e = exp(-t/tau),
    phi = 1.5 tau / (tau - t_m) [exp(-t/tau) - exp(-t/t_m)]. Runs at dt and dt/2 converge at second
    order (no restart inside the waveform) and their Richardson extrapolation meets 1e-6."""
    ts = np.linspace(0.5, 10.0, 20)
    if case == "ac":
        f = 0.1
        w = 2 * np.pi * f
        pulse = pulses.ac(f)
        exact = 1.5 * (np.sin(w * ts) - w * T_M * np.cos(w * ts) + w * T_M * np.exp(-ts / T_M)) / (1 + (w * T_M) ** 2)
    else:
        tau = 3.0
        pulse = pulses.exponential(tau)
        exact = 1.5 * tau / (tau - T_M) * (np.exp(-ts / tau) - np.exp(-ts / T_M))
    coarse, fine = (_sphere_tmp(pulse, 10.0, dt, ts) for dt in (0.04, 0.02))
    e_coarse, e_fine = np.max(np.abs(coarse - exact)), np.max(np.abs(fine - exact))
    assert np.log2(e_coarse / e_fine) > 1.8, (e_coarse, e_fine)
    assert np.max(np.abs(fine + (fine - coarse) / 3 - exact)) < 1e-6


@pytest.mark.slow  # ~15 s of compile; derivatives with respect to pulse parameters are checked by default in tests/test_design.py
def test_derivatives_with_respect_to_frequency_and_decay_time():
    """jacfwd of the TMP through solve with respect to frequency, decay time and amplitude equals
    central differences (fixed step plan)."""
    physics = jaxves.Physics(nu=0.99, chi=1.0, beta=0.0, sigma_r=SIGMA_R)
    numerics = jaxves.Numerics(n=16, dt=0.1)
    sphere = jaxves.sphere(16)
    n_steps = jaxves.plan_steps(pulses.ac(0.2) * pulses.exponential(2.0), 3.0, numerics)

    @jax.jit
    def tmp_end(p):
        pulse = pulses.ac(p[0]) * pulses.exponential(p[1], amplitude=p[2])
        return jaxves.solve(sphere, physics, pulse, 3.0, numerics, n_steps=n_steps).ys["tmp_pole"][-1]

    p0 = jnp.array([0.2, 2.0, 1.3])
    jac = jax.jacfwd(tmp_end)(p0)
    h = 1e-5
    fd = [(tmp_end(p0.at[i].add(h)) - tmp_end(p0.at[i].add(-h))) / (2 * h) for i in range(3)]
    assert min(abs(float(x)) for x in fd) > 1e-3
    np.testing.assert_allclose(jac, fd, rtol=1e-6)


def test_bad_waveform_input_is_refused():
    with pytest.raises(ValueError, match="frequency"):
        pulses.ac(0.0)
    with pytest.raises(ValueError, match="frequency"):
        pulses.ac(-1.0)
    with pytest.raises(ValueError, match="tau"):
        pulses.exponential(0.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        pulses.waveform([0.0, 1.0, 1.0], [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        pulses.waveform([0.0, 1.0, 2.0], [0.0, np.nan, 2.0])
    with pytest.raises(ValueError, match="steps_per_scale"):
        jaxves.Numerics(steps_per_scale=2)
    with pytest.raises(TypeError, match="combine"):
        pulses.dc() * "x"


def test_drive_runs_through_simulate_and_round_trips_through_the_data_file(tmp_path):
    from jaxves import io

    pulse = pulses.ac(0.2, width=2.0, amplitude=1.5) + pulses.exponential(1.0) * 0.1
    physics = jaxves.Physics(beta=2.0)
    numerics = jaxves.Numerics(n=16, dt=0.1)
    res = jaxves.simulate(jaxves.initial_shape(0.9, 16), physics, pulse, 3.0, numerics, save_every=1.0)
    assert res.ok and res.metadata["pulse"] == pulse.describe()
    # the steps resolve the waveform: at most period / steps_per_scale, and the level is e(t) at each step end
    assert np.max(np.diff(res.t)) <= 5.0 / numerics.steps_per_scale + 1e-12
    np.testing.assert_allclose(res.level[1:], pulse.amplitude(res.t[1:] - 1e-12), atol=1e-9)
    path = tmp_path / "ac.nc"
    io.save(res, path, physics=physics, numerics=numerics, pulse=pulse)
    loaded, info = io.load(path)
    assert info["pulse"].describe() == pulse.describe()
    t = np.linspace(0, 3, 31)
    np.testing.assert_allclose(info["pulse"].amplitude(t), pulse.amplitude(t), atol=0)
    np.testing.assert_allclose(loaded.aspect_ratio, res.aspect_ratio, atol=0)


def test_config_files_take_waveforms_in_laboratory_units(tmp_path):
    from jaxves import cli

    spec = cli.load_config("examples/ac-lab.toml")
    t_c = spec.dimensional.t_c
    np.testing.assert_allclose(spec.pulse.amplitude(0.25 / (20 * t_c)), 1.0, atol=1e-12)  # a quarter period of 20 Hz
    assert spec.pulse.n_segments == 2 and spec.pulse.marks()[0][0] == pytest.approx(0.2 / t_c)
    base = {"physics": {"beta": 1.0}, "run": {"t_end": 5.0}}
    exp = cli.spec_from_config(dict(base, pulse={"kind": "exponential", "tau": "t_m", "amplitude": 2.0}))
    np.testing.assert_allclose(exp.pulse.amplitude(10.5), 2.0 * np.exp(-1.0), atol=1e-12)
    trace = tmp_path / "scope.csv"
    trace.write_text("t,e\n0,0\n1,1\n2,0.5\n3,0\n")
    spec = cli.spec_from_config(dict(base, pulse={"kind": "waveform", "file": str(trace)}))
    np.testing.assert_allclose(spec.pulse.amplitude(np.array([1.0, 2.0])), [1.0, 0.5], atol=1e-14)
    trace.write_text("t,e\n0,0\n1,1\n1,0.5\n")
    with pytest.raises(cli.ConfigError, match="strictly increasing"):
        cli.spec_from_config(dict(base, pulse={"kind": "waveform", "file": str(trace)}))
    with pytest.raises(cli.ConfigError, match="frequency_hz needs a \\[dimensional\\]"):
        cli.spec_from_config(dict(base, pulse={"kind": "ac", "frequency_hz": 100.0}))
    with pytest.raises(cli.ConfigError, match="frequency"):
        cli.spec_from_config(dict(base, pulse={"kind": "ac", "frequency": -1.0}))


@pytest.mark.parametrize("name, kind, scale", [("ac-khz-lab", "sin(2 pi 100 t", 100.0), ("exponential-lab", "exp(-t/5)", 5.0)])
def test_laboratory_ac_and_exponential_configs_convert_their_units(name, kind, scale):
    """100 kHz and 5 ms with t_c = a C_m / sigma_e = 1 ms: f = 100 / t_c and tau = 5 t_c."""
    from jaxves import cli

    spec = cli.load_config(f"examples/{name}.toml")
    assert spec.dimensional.t_c == pytest.approx(1e-3, rel=1e-12)
    assert spec.pulse.describe().startswith(kind)
    assert float(spec.pulse.time_scale) == pytest.approx(1.0 / scale if name.startswith("ac") else scale, rel=1e-12)
    assert spec.numerics.field_model == "auto"
