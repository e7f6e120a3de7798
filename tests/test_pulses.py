"""Tests for jaxves.pulses: amplitudes, segments/steps, gradients, vmap, ramps, errors."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxves import pulses
from jaxves.pulses import Pulse, bipolar, dc, schedule, two_step, unipolar


def energy(pulse, t_end, n_steps):
    """int_0^t_end e(t)^2 dt from the step decomposition."""
    _, dt, lv = pulse.step_times(t_end, n_steps)
    return jnp.sum(dt * lv**2)


# ---------------------------------------------------------------- amplitudes
def test_dc_amplitude():
    p = dc()
    t = jnp.array([0.0, 1.0, 1e6])
    np.testing.assert_array_equal(p.amplitude(t), [1.0, 1.0, 1.0])
    assert p.switch_times.shape == (0,) and p.levels.shape == (1,)


def test_unipolar_amplitude_right_continuous():
    p = unipolar(10.5)
    t = jnp.array([0.0, 5.0, 10.4999, 10.5, 11.0, 100.0])
    np.testing.assert_array_equal(p.amplitude(t), [1, 1, 1, 0, 0, 0])
    assert float(p.amplitude(3.0)) == 1.0  # scalar input
    assert p(jnp.array(12.0)) == 0.0  # __call__ alias


def test_bipolar_amplitude():
    p = bipolar(5.25, 5.25)
    t = jnp.array([0.0, 5.0, 5.25, 10.0, 10.5, 20.0])
    np.testing.assert_array_equal(p.amplitude(t), [1, 1, -1, -1, 0, 0])


def test_two_step_amplitude():
    p = two_step(17.0, 4.0, 0.35)
    t = jnp.array([0.0, 16.9, 17.0, 20.9, 21.0, 30.0])
    np.testing.assert_allclose(p.amplitude(t), [1, 1, math.sqrt(0.35), math.sqrt(0.35), 0, 0], rtol=1e-15)
    # force scale beta e^2 drops by the ratio
    assert float(p.amplitude(18.0)) ** 2 == pytest.approx(0.35, rel=1e-15)


def test_amplitude_vectorised_2d():
    p = bipolar(1.0, 2.0)
    t = jnp.array([[0.5, 1.5], [2.5, 3.5]])
    np.testing.assert_array_equal(p.amplitude(t), [[1, -1], [-1, 0]])


def test_schedule_forms():
    # len(times) == len(amplitudes) + 1: off after the last time
    p = schedule([0.0, 2.0, 5.0], [1.0, -0.5])
    np.testing.assert_array_equal(p.amplitude(jnp.array([1.0, 2.0, 4.9, 5.0, 9.0])), [1, -0.5, -0.5, 0, 0])
    assert p.end_of_field() == 5.0
    # len(times) == len(amplitudes): last level holds forever
    q = schedule([0.0, 3.0], [1.0, 0.5])
    np.testing.assert_array_equal(q.amplitude(jnp.array([1.0, 3.0, 1e5])), [1, 0.5, 0.5])
    assert q.end_of_field() == math.inf
    # a schedule reproduces the named pulses
    bp = schedule([0, 5, 10], [1, -1])
    t = jnp.linspace(0, 20, 81)
    np.testing.assert_array_equal(bp.amplitude(t), bipolar(5.0, 5.0).amplitude(t))


def test_pulse_is_pytree_with_two_array_leaves():
    p = two_step(3.0, 7.5, 0.35)
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == 2
    assert all(leaf.dtype == jnp.float64 for leaf in leaves)


# --------------------------------------------------- segments / steps / steps
def test_segments_clipping():
    s, e, lv = unipolar(10.5).segments(44.0)
    np.testing.assert_array_equal(s, [0.0, 10.5])
    np.testing.assert_array_equal(e, [10.5, 44.0])
    np.testing.assert_array_equal(lv, [1.0, 0.0])
    # pulse longer than the run: second segment has zero length
    s, e, _ = unipolar(50.0).segments(44.0)
    np.testing.assert_array_equal(s, [0.0, 44.0])
    np.testing.assert_array_equal(e, [44.0, 44.0])
    s, e, lv = dc().segments(7.0)
    np.testing.assert_array_equal(s, [0.0])
    np.testing.assert_array_equal(e, [7.0])


def test_steps_counts():
    assert unipolar(10.5).steps(44.0, 0.1) == (105, 335)
    assert unipolar(10.5).steps(44.0, 1.0) == (11, 34)
    assert bipolar(5.25, 5.25).steps(44.0, 1.0) == (6, 6, 34)
    assert dc().steps(44.0, 0.01) == (4400,)
    # zero-length segment -> 0 steps; tiny segment -> 1 step
    assert unipolar(50.0).steps(44.0, 1.0) == (44, 0)
    assert two_step(1.0, 1e-6, 0.5).steps(3.0, 0.5) == (2, 1, 4)
    assert isinstance(unipolar(1.0).steps(2.0, 0.3), tuple)


def _check_consistent(p, t_end, dt_target):
    n = p.steps(t_end, dt_target)
    t0, dt, lv = (np.asarray(x) for x in p.step_times(t_end, n))
    assert t0.shape == dt.shape == lv.shape == (sum(n),)
    np.testing.assert_allclose(math.fsum(dt), t_end, rtol=1e-14)
    np.testing.assert_allclose(np.sum(dt), t_end, rtol=1e-14)
    assert float(t0[0]) == 0.0
    np.testing.assert_allclose(t0[-1] + dt[-1], t_end, rtol=1e-14)
    np.testing.assert_allclose(t0[1:], t0[:-1] + dt[:-1], rtol=0, atol=1e-12)
    assert float(np.max(dt)) <= dt_target * (1 + 1e-9)
    # per-step level is the amplitude inside the step
    np.testing.assert_array_equal(lv, p.amplitude(t0 + 0.5 * dt))
    # the segments are integrated one after the other with dt = len_i / n_i
    starts, ends = (np.asarray(x) for x in p.segments(t_end)[:2])
    k = 0
    for i, ni in enumerate(n):
        if ni:
            np.testing.assert_allclose(dt[k:k + ni], (ends[i] - starts[i]) / ni, rtol=1e-15)
        k += ni


@pytest.mark.parametrize(
    "p", [dc(), unipolar(10.5), bipolar(5.25, 5.25), two_step(17.0, 4.0, 0.35),
          schedule([0, 0.3, 2.2, 9.0], [1, -1, 0.5]), unipolar(50.0)],
    ids=lambda p: p.describe())
def test_step_times_consistency(p):
    _check_consistent(p, 44.0, 0.37)
    _check_consistent(p, 44.0, 1.0)


def test_energy_integral_exact():
    p = two_step(17.0, 4.0, 0.35)
    assert float(energy(p, 44.0, p.steps(44.0, 0.5))) == pytest.approx(17.0 + 0.35 * 4.0, rel=1e-14)
    p = bipolar(5.25, 5.25)
    assert float(energy(p, 44.0, p.steps(44.0, 0.5))) == pytest.approx(10.5, rel=1e-14)


# ------------------------------------------------------------------ gradients
def test_grad_energy_unipolar_width():
    n = unipolar(10.5).steps(44.0, 0.5)
    f = lambda w: energy(unipolar(w), 44.0, n)  # noqa: E731  energy = min(w, t_end)
    assert float(jax.grad(f)(10.5)) == pytest.approx(1.0, rel=1e-12)
    assert float(jax.jit(jax.grad(f))(7.3)) == pytest.approx(1.0, rel=1e-12)
    # pulse past t_end: no sensitivity
    n2 = unipolar(50.0).steps(44.0, 0.5)
    f2 = lambda w: energy(unipolar(w), 44.0, n2)  # noqa: E731
    assert float(jax.grad(f2)(50.0)) == 0.0


def test_grad_energy_two_step_and_bipolar():
    n = two_step(17.0, 4.0, 0.35).steps(44.0, 0.5)
    g = jax.grad(lambda a, b, q: energy(two_step(a, b, q), 44.0, n), argnums=(0, 1, 2))(17.0, 4.0, 0.35)
    np.testing.assert_allclose([float(x) for x in g], [1.0, 0.35, 4.0], rtol=1e-12)
    nb = bipolar(5.0, 3.0).steps(44.0, 0.5)
    gb = jax.grad(lambda a, b: energy(bipolar(a, b), 44.0, nb), argnums=(0, 1))(5.0, 3.0)
    np.testing.assert_allclose([float(x) for x in gb], [1.0, 1.0], rtol=1e-12)


def test_grad_through_scan_relaxation_ode():
    """x' = e(t)^2 - x, x(0)=0, stepped exactly per step in lax.scan.

    For UP(w): x(T) = exp(-(T - w)) (1 - exp(-w)), so
    dx(T)/dw = exp(-(T - w)) (1 - exp(-w)) + exp(-T).  The gradient flows only
    through dt = len_i / n_i (no events)."""
    T = 8.0
    n = unipolar(3.0).steps(T, 0.1)

    def final(w):
        _, dt, lv = unipolar(w).step_times(T, n)

        def body(x, inp):
            h, e = inp
            return x * jnp.exp(-h) + e**2 * (1 - jnp.exp(-h)), None

        x, _ = jax.lax.scan(body, jnp.zeros(()), (dt, lv))
        return x

    for w in (3.0, 2.7):
        exact = math.exp(-(T - w)) * (1 - math.exp(-w))
        assert float(final(w)) == pytest.approx(exact, rel=1e-12)
        dexact = math.exp(-(T - w)) * (1 - math.exp(-w)) + math.exp(-T)
        assert float(jax.grad(final)(w)) == pytest.approx(dexact, rel=1e-10)


def test_grad_levels_schedule():
    n = (4, 4, 4)
    f = lambda amp: energy(schedule(jnp.array([0.0, 1.0, 3.0]), amp), 6.0, n)  # noqa: E731
    g = jax.grad(f)(jnp.array([2.0, -1.0]))
    np.testing.assert_allclose(g, [2 * 2.0 * 1.0, 2 * (-1.0) * 2.0], rtol=1e-14)


# ----------------------------------------------------------------------- vmap
def test_vmap_over_widths_fixed_n_steps():
    t_end = 20.0
    widths = jnp.array([1.0, 5.25, 10.5, 19.0, 25.0])
    n = unipolar(float(jnp.max(widths[widths < t_end]))).steps(t_end, 0.25)
    t0, dt, lv = (np.asarray(x) for x in jax.vmap(lambda w: unipolar(w).step_times(t_end, n))(widths))
    assert t0.shape == dt.shape == lv.shape == (5, sum(n))
    np.testing.assert_allclose(np.sum(dt, axis=1), t_end, rtol=1e-14)
    np.testing.assert_allclose(np.sum(dt * lv**2, axis=1), np.minimum(widths, t_end), rtol=1e-14)
    for i, w in enumerate(widths):
        ref = unipolar(float(w)).step_times(t_end, n)
        for a, b in zip((t0[i], dt[i], lv[i]), ref):
            np.testing.assert_allclose(a, b, rtol=1e-15)
    # vmapped gradient
    g = jax.vmap(jax.grad(lambda w: energy(unipolar(w), t_end, n)))(widths)
    np.testing.assert_allclose(g, [1, 1, 1, 1, 0], atol=1e-12)


# ------------------------------------------------------------------ rise time
def test_rise_time_ramp_values():
    p = unipolar(3.0, rise_time=0.5)
    t = jnp.array([0.0, 2.99, 3.0, 3.1, 3.25, 3.5, 4.0])
    np.testing.assert_allclose(p.amplitude(t), [1, 1, 1, 0.8, 0.5, 0.0, 0.0], atol=1e-15)
    assert float(p.amplitude(3.5)) == 0.0 and float(p.amplitude(10.0)) == 0.0  # exact zero after ramp
    assert p.end_of_field() == 3.5
    assert p.rise_time == 0.5
    b = bipolar(2.0, 2.0, rise_time=1.0)
    np.testing.assert_allclose(b.amplitude(jnp.array([2.0, 2.5, 3.0, 4.0, 4.5, 5.0])),
                               [1, 0, -1, -1, -0.5, 0], atol=1e-15)


def test_rise_time_overlapping_ramps():
    # rise longer than the gap between switches: ramps superpose, stay continuous
    p = bipolar(1.0, 0.5, rise_time=1.0)
    t = jnp.linspace(0.0, 3.0, 3001)
    a = p.amplitude(t)
    assert float(jnp.max(jnp.abs(jnp.diff(a)))) < 3e-3
    np.testing.assert_allclose(p.amplitude(jnp.array([1.5, 2.0, 2.5, 3.0])), [0.0, -0.5, 0.0, 0.0], atol=1e-15)


def test_rise_time_step_levels_at_step_end():
    p = two_step(2.0, 2.0, 0.25, rise_time=0.4)
    n = p.steps(6.0, 0.05)
    t0, dt, lv = p.step_times(6.0, n)
    np.testing.assert_allclose(lv, p.amplitude(t0 + dt), rtol=0, atol=1e-15)
    np.testing.assert_allclose(jnp.sum(dt), 6.0, rtol=1e-14)
    # energy converges to the exact ramped integral with dt
    ramp = lambda a, b, r: r * (a * a + a * b + b * b) / 3  # noqa: E731
    exact = 2.0 + ramp(1.0, 0.5, 0.4) + 0.25 * (2.0 - 0.4) + ramp(0.5, 0.0, 0.4)
    assert float(jnp.sum(dt * lv**2)) == pytest.approx(exact, abs=0.05 * 2)
    fine = p.steps(6.0, 0.001)
    _, dtf, lvf = p.step_times(6.0, fine)
    assert float(jnp.sum(dtf * lvf**2)) == pytest.approx(exact, abs=2e-3)
    # differentiable in the widths with a ramp too
    # (lengthening the first step translates the rest of the pulse: dE/dw1 = 1,
    # dE/dw2 = ratio)
    g = jax.grad(lambda a, b: energy(two_step(a, b, 0.25, rise_time=0.4), 6.0, fine), argnums=(0, 1))(2.0, 2.0)
    np.testing.assert_allclose([float(x) for x in g], [1.0, 0.25], atol=1e-3)
    assert p.describe() == "two-step(2,2,ratio=0.25) rise=0.4"


# --------------------------------------------------- describe / marks / end
def test_describe():
    assert dc().describe() == "DC"
    assert unipolar(10.5).describe() == "UP(10.5)"
    assert bipolar(5.25, 5.25).describe() == "BP(5.25,5.25)"
    assert two_step(17.0, 4.0, 0.35).describe() == "two-step(17,4,ratio=0.35)"
    assert schedule([0, 5, 10], [1, -1]).describe() == "schedule(0:1,5:-1,10:0)"


def test_marks_and_end_of_field():
    assert dc().marks() == []
    assert dc().end_of_field() == math.inf
    assert unipolar(10.5).marks() == [(10.5, "pulse end")]
    assert unipolar(10.5).end_of_field() == 10.5
    assert bipolar(5.25, 5.25).marks() == [(5.25, "reversal"), (10.5, "pulse end")]
    assert bipolar(5.25, 5.25).end_of_field() == 10.5
    assert two_step(17.0, 4.0, 0.35).marks() == [(17.0, "field reduced"), (21.0, "pulse end")]
    assert two_step(17.0, 4.0, 0.35).end_of_field() == 21.0
    assert schedule([0, 1, 2, 3], [0, 1, 0.5]).marks() == [(1.0, "field on"), (2.0, "field reduced"),
                                                            (3.0, "pulse end")]
    assert schedule([0, 1], [0.5, 1]).marks() == [(1.0, "field increased")]
    # restricted to a window
    assert unipolar(10.5).end_of_field(44.0) == 10.5
    assert unipolar(10.5).end_of_field(5.0) == math.inf
    assert dc().end_of_field(44.0) == math.inf
    assert schedule([0, 1, 2, 50], [1, 0, 1]).end_of_field(44.0) == math.inf
    assert schedule([0, 1, 50, 60], [1, 0, 1]).end_of_field(44.0) == 1.0
    assert schedule([0, 1, 50, 60], [1, 0, 1]).end_of_field() == 60.0
    assert bipolar(2.0, 2.0).marks(t_end=3.0) == [(2.0, "reversal")]
    # usable under jit
    assert float(jax.jit(lambda w: unipolar(w).end_of_field())(3.0)) == 3.0


# --------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "make, words",
    [
        (lambda: unipolar(-1.0), ["width", "[0, inf)"]),
        (lambda: unipolar(float("nan")), ["width", "finite"]),
        (lambda: unipolar(float("inf")), ["width", "finite"]),
        (lambda: bipolar(1.0, -2.0), ["d2", "[0, inf)"]),
        (lambda: bipolar(-1.0, 2.0), ["d1", "[0, inf)"]),
        (lambda: two_step(1.0, 2.0, -0.1), ["ratio", "[0, inf)"]),
        (lambda: two_step(1.0, 2.0, float("inf")), ["ratio", "[0, inf)"]),
        (lambda: two_step(-1.0, 2.0, 0.3), ["width1"]),
        (lambda: two_step(1.0, -2.0, 0.3), ["width2"]),
        (lambda: schedule([0, 2, 1], [1, 1]), ["times", "strictly increasing"]),
        (lambda: schedule([0, 1, 1], [1, 1]), ["times", "strictly increasing"]),
        (lambda: schedule([1, 2], [1]), ["times[0]", "0"]),
        (lambda: schedule([0, 1, 2, 3], [1]), ["len(times)"]),
        (lambda: schedule([0, float("nan")], [1]), ["times", "finite"]),
        (lambda: schedule([0, 1], [float("inf")]), ["amplitudes", "finite"]),
        (lambda: Pulse([2.0, 1.0], [1.0, 0.0, 1.0]), ["switch_times", "non-decreasing"]),
        (lambda: Pulse([1.0], [1.0]), ["levels"]),
        (lambda: unipolar(1.0, rise_time=-0.1), ["rise_time"]),
    ],
)
def test_validation_errors(make, words):
    with pytest.raises(ValueError) as info:
        make()
    for w in words:
        assert w in str(info.value)


def test_float32_input_refused():
    with pytest.raises(TypeError, match="float64"):
        unipolar(jnp.asarray(1.0, dtype=jnp.float32))


def test_checks_skipped_for_tracers():
    # a negative traced width is not checked (no error), but concrete one is
    val = jax.jit(lambda w: unipolar(w).amplitude(0.5))(-1.0)
    assert float(val) == 0.0


def test_steps_needs_concrete_values():
    with pytest.raises(TypeError, match="concrete"):
        jax.jit(lambda w: jnp.asarray(unipolar(w).steps(10.0, 0.1)))(1.0)
    with pytest.raises(ValueError, match="dt"):
        unipolar(1.0).steps(10.0, 0.0)


def test_step_times_errors():
    p = unipolar(1.0)
    with pytest.raises(ValueError, match="one entry per segment"):
        p.step_times(10.0, (10,))
    with pytest.raises(ValueError, match="0 steps"):
        p.step_times(10.0, (10, 0))
    with pytest.raises(ValueError, match="positive sum"):
        p.step_times(10.0, (0, 0))


def test_module_exports():
    for name in ("dc", "unipolar", "bipolar", "two_step", "schedule", "Pulse"):
        assert hasattr(pulses, name)


# ---------------------------------------------------------------- graded steps after switches
def test_graded_steps_start_every_segment_small_and_fill_it():
    from jaxves import Numerics

    numerics = Numerics(n=16, dt=0.1, switch_start=0.1, switch_window=0.45)  # growth 1 + 0.09 / 0.45 = 1.2
    ramp = numerics.ramp()
    # 0.1 * 1.2^k while below 1 (13 steps), relative to dt
    np.testing.assert_allclose(np.asarray(ramp), 0.1 * 1.2 ** np.arange(13), rtol=1e-14)
    assert ramp[-1] < 1.0 <= ramp[-1] * 1.2
    assert Numerics(switch_start=0.0).ramp() == () == Numerics(switch_start=1.0).ramp() == Numerics(switch_window=0).ramp()
    assert Numerics(dt=0.05).switch_growth == pytest.approx(1.0475) and Numerics(dt=0.025).switch_growth == pytest.approx(1.02375)
    with pytest.raises(ValueError, match="switch_window"):
        Numerics(dt=0.1, switch_window=0.05)
    p = bipolar(1.0, 1.5)
    n = p.steps(4.0, 0.1, ramp)
    t0, dt, lv = (np.asarray(x) for x in p.step_times(4.0, n, ramp))
    np.testing.assert_allclose(np.sum(dt), 4.0, rtol=1e-14)
    np.testing.assert_allclose(t0[1:], t0[:-1] + dt[:-1], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(lv, p.amplitude(t0 + 0.5 * dt))
    k = 0
    for ni, length in zip(n, (1.0, 1.5, 1.5)):
        seg = dt[k:k + ni]
        uniform = length / math.ceil(length / 0.1 - 1e-9)  # the equal steps keep their size and grid
        slots = math.ceil(sum(ramp))
        assert ni == round(length / uniform) - slots + len(ramp)
        np.testing.assert_allclose(seg[len(ramp):], uniform, rtol=1e-12)
        # the ramp: the relative sizes, scaled by one factor in [1, 1 + 1/slots) to fill `slots` equal steps
        np.testing.assert_allclose(seg[:len(ramp)].sum(), slots * uniform, rtol=1e-12)
        scale = seg[0] / (ramp[0] * uniform)
        assert 1.0 <= scale < 1.0 + 1.0 / slots
        np.testing.assert_allclose(seg[:len(ramp)], scale * uniform * np.asarray(ramp), rtol=1e-12)
        k += ni
    # step ratio bounded by the growth (zero-stability of variable-step BDF2)
    assert np.max(dt[1:] / dt[:-1]) <= 1.2 + 1e-12


def test_graded_steps_short_segment_and_switch_time_gradient():
    ramp = tuple(0.05 * 1.25 ** k for k in range(14))
    p = unipolar(0.2)  # shorter than the ramp (0.43 at dt = 0.1)
    n = p.steps(2.0, 0.1, ramp)
    # too short for the ramp: graded steps only, the shortest covering prefix (0.05 ... 0.05 * 1.25^10 sums to 2.07 dt)
    assert n[0] == 11
    _, dt, _ = p.step_times(2.0, n, ramp)
    first = np.asarray(dt)[: n[0]]
    np.testing.assert_allclose(np.sum(first), 0.2, rtol=1e-14)
    np.testing.assert_allclose(first[1:] / first[:-1], 1.25, rtol=1e-12)  # the ramp's ratio, no jump
    assert first.max() < 0.1  # below dt
    # smooth in the switch time: d/dw sum(dt * level^2) = 1 (energy of a unit pulse of width w)
    def field_energy(w):
        _, dts, levels = unipolar(w).step_times(2.0, n, ramp)
        return jnp.sum(dts * levels**2)

    g = jax.grad(field_energy)(0.2)
    np.testing.assert_allclose(float(g), 1.0, rtol=1e-12)
    with pytest.raises(ValueError, match="ramp"):
        p.steps(2.0, 0.1, (0.5, 1.5))


@pytest.mark.parametrize("p", [unipolar(10.5), two_step(17.0, 4.0, 0.35), schedule([0, 0.3, 2.2, 9.0], [1, -1, 0.5])],
                         ids=lambda p: p.describe())
def test_concrete_step_plan_in_numpy_equals_the_traced_plan(p, caplog):
    """A concrete pulse plans its steps in numpy (the host planning of a fresh process compiles nothing: a
    compile costs 10-60 ms there, benchmarks/results/speed.md); the traced plan (inside jit, as under grad
    or vmap) gives the same steps, to the last bit of the same arithmetic."""
    import logging

    ramp = (0.25, 0.5)
    n_steps = p.steps(44.0, 0.37, ramp)
    jax.clear_caches()  # what earlier tests compiled is compiled again, where it is compiled at all
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level(logging.WARNING, logger="jax"):
            host = p.step_times(44.0, n_steps, ramp)
    finally:
        jax.config.update("jax_log_compiles", False)
    assert not [r for r in caplog.records if r.getMessage().startswith("Compiling")]
    assert all(isinstance(x, np.ndarray) for x in host)
    traced = jax.jit(lambda q, t: q.step_times(t, n_steps, ramp))(p, jnp.asarray(44.0))
    for a, b in zip(host, traced):
        np.testing.assert_allclose(a, np.asarray(b), rtol=1e-15, atol=0)
