"""Error-controlled steps (Numerics(rtol=...), jaxves.adaptive): the achieved error follows the
tolerance, steps land on switches, vmap members step independently, forward-mode derivatives,
the step budget and bad input."""
import jax
import numpy as np
import pytest

import jaxves
from jaxves import design, inference, pulses, units
from jaxves.integrate import STATUS_STEPS

N = 16
PHYSICS = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
PULSE = pulses.unipolar(PHYSICS.t_m)  # UP(t_m): a switch-off at t = 10.5
T_END = 14.0
TS = np.linspace(0.0, T_END, 29)
SHAPE = jaxves.initial_shape(0.9, N)


def _adaptive(rtol, physics=PHYSICS, saveat=None, **kw):
    numerics = jaxves.Numerics(n=N, dt=0.5, rtol=rtol, atol=rtol, **kw)
    return jaxves.solve(SHAPE, physics, PULSE, T_END, numerics, saveat or jaxves.SaveAt(ts=TS))


@pytest.fixture(scope="module")
def reference():
    """AR(t) of fixed steps dt = 0.0025 (5e-6 from dt = 0.00125 at this n, measured)."""
    sol = jaxves.solve(SHAPE, PHYSICS, PULSE, T_END, jaxves.Numerics(n=N, dt=0.0025), jaxves.SaveAt(ts=TS))
    return np.asarray(sol.ys["aspect_ratio"])


def test_achieved_error_follows_the_requested_tolerance(reference):
    """AR error against the fine fixed-step run falls with rtol: measured 4.2e-3, 1.6e-3, 6.0e-4 at
    rtol = 1e-4, 1e-5, 1e-6 (2.6-2.7x a decade: the tolerance bounds each step's local error, the
    AR error is global, ~40-600 rtol here), with 129, 217, 415 steps and < 10 % rejected. Bounds:
    at least 2x a decade, and at most 2x the measured errors."""
    errors, steps = [], []
    for rtol, measured in ((1e-4, 4.2e-3), (1e-5, 1.6e-3), (1e-6, 6.0e-4)):
        sol = _adaptive(rtol)
        assert sol.ok, sol.message
        errors.append(float(np.max(np.abs(np.asarray(sol.ys["aspect_ratio"]) - reference))))
        steps.append(int(sol.steps_taken))
        assert errors[-1] < 2 * measured, (rtol, errors[-1])
        assert int(sol.steps_rejected) < 0.2 * steps[-1]
    assert errors[0] > 2 * errors[1] > 4 * errors[2], errors
    assert steps[0] < steps[1] < steps[2], steps


def test_steps_land_on_the_switch_and_on_t_end():
    sol = _adaptive(1e-5, saveat=jaxves.SaveAt(ts=TS, steps=True))
    t = np.asarray(sol.steps["t"])
    t = t[np.isfinite(t)]
    assert t.size == int(sol.steps_taken)
    assert np.min(np.abs(t - float(PHYSICS.t_m))) < 1e-12 and abs(t[-1] - T_END) < 1e-12
    steps = np.diff(np.concatenate([[0.0], t]))
    assert np.all(steps > 0) and np.all(steps <= 0.5 + 1e-12)
    assert np.max(steps[1:] / steps[:-1]) <= 2.0 + 1e-9  # growth bound of variable-step BDF2


def test_pulse_kinds_share_one_compiled_program(caplog):
    """Pulses padded to solver.ADAPTIVE_SWITCHES switches (Pulse.padded): DC, UP and BP runs compile
    the error-controlled program at most once between them (once per kind without the padding), and
    the padding leaves the amplitude on [0, t_end] unchanged."""
    import logging

    kinds = (pulses.dc(), pulses.unipolar(2.0), pulses.bipolar(1.0, 1.0))
    t = np.linspace(0.0, 2.0, 201)
    for pulse in kinds:
        np.testing.assert_array_equal(pulse.padded(2, 2.0).amplitude(t), pulse.amplitude(t))
    numerics = jaxves.Numerics(n=N, dt=0.5, rtol=1e-4, atol=1e-4, max_steps=300)
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level(logging.DEBUG, logger="jax"):
            for pulse in kinds:
                assert int(jaxves.solve(SHAPE, PHYSICS, pulse, 2.0, numerics).status) == 0
    finally:
        jax.config.update("jax_log_compiles", False)
    compiles = [r for r in caplog.records if "XLA compilation" in r.getMessage() and "_solve_adaptive" in r.getMessage()]
    assert len(compiles) <= 1
    with pytest.raises(ValueError, match="count = 1 is below"):
        pulses.bipolar(1.0, 1.0).padded(1, 2.0)


@pytest.mark.slow  # ~45 s; the batched sweep path (lax.map) is in tests/test_sweep.py
def test_vmap_members_step_independently():
    """A batch over beta equals each member run alone (to 1e-10: batched linear algebra rounds
    differently, measured 8e-12) with the same steps, and the members take different steps."""
    betas = np.array([1.0, 3.0])
    numerics = jaxves.Numerics(n=N, dt=0.5, rtol=1e-5, atol=1e-5)

    def run(beta):
        physics = jaxves.Physics(nu=0.9, chi=0.01, beta=beta, sigma_r=0.1)
        sol = jaxves.solve(SHAPE, physics, PULSE, T_END, numerics, jaxves.SaveAt(ts=TS))
        return sol.ys["aspect_ratio"], sol.steps_taken

    batch_ar, batch_steps = jax.vmap(run)(betas)
    for i, beta in enumerate(betas):
        ar, steps = run(float(beta))
        np.testing.assert_allclose(batch_ar[i], ar, rtol=0, atol=1e-10)
        assert int(batch_steps[i]) == int(steps)
    assert int(batch_steps[0]) != int(batch_steps[1])


@pytest.mark.slow  # ~60 s: jvp through the error-controlled loop
def test_forward_derivative_through_the_steps_taken():
    """d AR(t_m) / d beta by jax.jvp through the error-controlled run (the steps taken, the
    controller's proposals held fixed) against the same derivative of fixed steps dt = 0.0025
    (measured 0.67649 against 0.67676: 4e-4 relative, the runs' own error; central differences
    of either are noisier, ~1e-2, where relabelling switches on or off with beta)."""
    def ar_at_switch(beta, numerics):
        physics = jaxves.Physics(nu=0.9, chi=0.01, beta=beta, sigma_r=0.1)
        return jaxves.solve(SHAPE, physics, PULSE, float(PHYSICS.t_m), numerics).ys["aspect_ratio"][-1]

    slopes = [float(jax.jvp(lambda b: ar_at_switch(b, numerics), (2.0,), (1.0,))[1])
              for numerics in (jaxves.Numerics(n=N, dt=0.5, rtol=1e-7, atol=1e-7), jaxves.Numerics(n=N, dt=0.0025))]
    assert abs(slopes[0] - slopes[1]) < 2e-3 * abs(slopes[1]), slopes


def test_the_step_budget_stops_the_run_with_its_own_message():
    sol = _adaptive(1e-6, max_steps=50)
    assert int(sol.status) == STATUS_STEPS and int(sol.steps_taken) + int(sol.steps_rejected) == 50
    assert "max_steps" in sol.message and float(sol.fail_time) < T_END


@pytest.mark.parametrize("field, value", [("rtol", -1e-3), ("rtol", 0.5), ("atol", 0.0), ("max_steps", 0)])
def test_bad_tolerances_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        jaxves.Numerics(**{field: value})


def test_planned_steps_and_tolerances_do_not_mix():
    with pytest.raises(ValueError, match="n_steps"):
        jaxves.solve(SHAPE, PHYSICS, PULSE, T_END, jaxves.Numerics(n=N, rtol=1e-4), n_steps=(10, 10))


def test_simulate_in_chunks_takes_the_steps_of_solve():
    """simulate with rtol > 0 (chunks of at most 40 attempts and 3 frames) gives the run of solve:
    the same number of steps, at the same times and with the same aspect ratio at the frames to
    1e-8 (two compiled programs round the error estimates differently, and the controller carries
    that into the step sizes: measured 1.8e-9 in the times)."""
    numerics = jaxves.Numerics(n=N, dt=0.5, rtol=1e-5, atol=1e-5)
    res = jaxves.simulate(SHAPE, PHYSICS, PULSE, T_END, numerics, save_every=1.0, steps_per_chunk=40,
                          frames_per_chunk=3)
    sol = jaxves.solve(SHAPE, PHYSICS, PULSE, T_END, numerics, jaxves.SaveAt(ts=res.frame_t, steps=True))
    assert res.ok and res.frame_t.size == 15 and res.metadata["rtol"] == 1e-5
    t = np.asarray(sol.steps["t"])
    assert res.t.size - 1 == int(sol.steps_taken)
    np.testing.assert_allclose(res.t[1:], t[np.isfinite(t)], rtol=0, atol=1e-8)
    np.testing.assert_allclose([float(res.shape_at(i).aspect_ratio) for i in range(res.frame_t.size)],
                               sol.ys["aspect_ratio"], rtol=0, atol=1e-8)


def test_simulate_keeps_every_frame_when_a_step_passes_several():
    """Frames every 0.05 with steps up to 0.5 in chunks of 3 frames: after the switch-off at t = 1 the
    step that ends a chunk passes frames of the next chunk (the run lost them, before the chunk saved
    those too). All 61 frames are there, at the dense output of solve's run to 1e-8 (the tolerance of
    test_simulate_in_chunks_takes_the_steps_of_solve)."""
    numerics = jaxves.Numerics(n=N, dt=0.5, rtol=1e-5, atol=1e-5)
    pulse = pulses.unipolar(1.0)
    res = jaxves.simulate(SHAPE, PHYSICS, pulse, 3.0, numerics, save_every=0.05, steps_per_chunk=7,
                          frames_per_chunk=3)
    np.testing.assert_allclose(res.frame_t, np.linspace(0.0, 3.0, 61), rtol=0, atol=1e-12)
    assert np.max(np.diff(res.t)) > 3 * 0.05  # some steps pass several frames
    sol = jaxves.solve(SHAPE, PHYSICS, pulse, 3.0, numerics, jaxves.SaveAt(ts=res.frame_t))
    np.testing.assert_allclose([float(res.shape_at(i).aspect_ratio) for i in range(res.frame_t.size)],
                               sol.ys["aspect_ratio"], rtol=0, atol=1e-8)


def test_entry_points_with_planned_steps_refuse_tolerances_before_compiling():
    numerics = jaxves.Numerics(n=N, rtol=1e-4)
    with pytest.raises(ValueError, match="rtol"):
        design.experiment(PHYSICS, PULSE, T_END, numerics)
    with pytest.raises(ValueError, match="rtol"):
        inference.Setting(units.seed_typical(sigma_e=1e-4, E0=1e5), 0.9, PULSE, numerics)
