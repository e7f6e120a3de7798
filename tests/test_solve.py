"""The pure solver API: jit, vmap, grad and jacfwd of jaxves.solve, dense output, status per member,
and the viscosity ratio following the physics through every entry point."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxves
from jaxves import design, pulses, sweep
from jaxves.integrate import make_step

NUM = jaxves.Numerics(n=16, dt=0.1, compile="quick")
T_END = 2.0


@pytest.fixture(scope="module")
def start16():
    return jaxves.initial_shape(0.9, 16)


def final_ar(shape, physics, pulse, n_steps, numerics=NUM):
    sol = jaxves.solve(shape, physics, pulse, T_END, numerics, n_steps=n_steps)
    return sol.ys["aspect_ratio"][-1]


def test_jit_of_solve_equals_eager_solve(start16):
    pulse = pulses.unipolar(1.0)
    n_steps = jaxves.plan_steps(pulse, T_END, NUM)
    saveat = jaxves.SaveAt(ts=jnp.linspace(0.0, T_END, 5), frames=jnp.array([1.0, 2.0]), steps=True)
    phys = jaxves.Physics(beta=2.0)
    eager = jaxves.solve(start16, phys, pulse, T_END, NUM, saveat)
    jitted = jax.jit(jaxves.solve, static_argnames=("n_steps",))(start16, phys, pulse, T_END, NUM, saveat,
                                                                 n_steps=n_steps)
    # jit traces lam, so it takes the general Stokes path (double layer times 1 - lam = 0): the same
    # numbers up to round-off, amplified over the 40 steps to ~1e-11 (measured 6e-12)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
    assert int(jitted.status) == 0 and jitted.frames["r"].shape == (2, 17)
    assert eager.steps["t"].size == sum(n_steps) and abs(float(eager.steps["t"][-1]) - T_END) < 1e-12


@pytest.mark.slow  # ~60 s; vmap is checked by default in tests/test_sweep.py and test_status_per_member_under_vmap
def test_vmap_over_beta_and_pulse_width_equals_unbatched_runs(start16):
    pulse = pulses.unipolar(1.0)
    widths = jnp.array([0.6, 0.9, 1.2])
    n_steps = jaxves.plan_steps(pulse, T_END, NUM, cover=[pulses.unipolar(float(w)) for w in widths])
    betas = jnp.array([0.5, 2.0, 3.0])
    batched = jax.vmap(lambda b: final_ar(start16, jaxves.Physics(beta=b), pulse, n_steps))(betas)
    single = [final_ar(start16, jaxves.Physics(beta=float(b)), pulse, n_steps) for b in betas]
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-12)
    assert len(set(np.round(np.asarray(batched), 6))) == 3  # the members differ

    phys = jaxves.Physics(beta=2.0)
    batched = jax.vmap(lambda w: final_ar(start16, phys, pulses.unipolar(w), n_steps))(widths)
    single = [final_ar(start16, phys, pulses.unipolar(float(w)), n_steps) for w in widths]
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-12)


@pytest.mark.slow  # ~60 s; vmap is checked by default in tests/test_sweep.py and test_status_per_member_under_vmap
def test_vmap_over_initial_shapes(start16):
    pulse = pulses.dc()
    n_steps = jaxves.plan_steps(pulse, 1.0, NUM)
    other = jaxves.initial_shape(0.95, 16)
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), start16, other)
    phys = jaxves.Physics(beta=1.0)
    batched = jax.vmap(lambda s: jaxves.solve(s, phys, pulse, 1.0, NUM, n_steps=n_steps).ys["aspect_ratio"])(stacked)
    # a traced shape takes the general path; the unbatched runs take the mirror path: equal to round-off
    for i, s in enumerate((start16, other)):
        np.testing.assert_allclose(batched[i], jaxves.solve(s, phys, pulse, 1.0, NUM).ys["aspect_ratio"], atol=1e-11)


@pytest.mark.slow  # ~110 s of compile; gradients of solve are checked by default in tests/test_design.py
def test_grad_and_jacfwd_match_central_differences(start16):
    """d(final aspect ratio)/d(width, beta, chi) by reverse mode (checkpointed) and forward mode against
    central differences of the same fixed-step program (h = 1e-5: truncation ~1e-10, round-off ~1e-10
    relative, so 1e-6 leaves a wide margin and still catches a missing term)."""
    n_steps = jaxves.plan_steps(pulses.unipolar(1.2), T_END, NUM)
    base = {"width": 1.0, "beta": 2.0, "chi": 0.05}

    @jax.jit
    def f(p):
        return final_ar(start16, jaxves.Physics(beta=p["beta"], chi=p["chi"]), pulses.unipolar(p["width"]), n_steps)

    rev = jax.grad(f)(base)
    fwd = jax.jacfwd(f)(base)
    h = 1e-5
    for name in base:
        fd = (f(dict(base, **{name: base[name] + h})) - f(dict(base, **{name: base[name] - h}))) / (2 * h)
        assert abs(float(fd)) > 1e-3, name  # a non-trivial derivative
        np.testing.assert_allclose(rev[name], fd, rtol=1e-6, err_msg=name)
        np.testing.assert_allclose(fwd[name], rev[name], rtol=1e-10, err_msg=name)


@pytest.mark.slow  # ~65 s; dense output against simulate is checked by default in tests/test_dynamics.py
def test_dense_output_between_steps_converges_at_the_scheme_order(start16):
    """SaveAt(ts) at times between steps against runs whose last step lands on them (equal steps, DC):
    the difference is the time-stepping error, second order for SBDF2 (ratio ~4 per halving of dt),
    and the quadratic interpolant adds less than that."""
    phys = jaxves.Physics(beta=2.0)
    ts = np.array([0.537, 1.213])
    errors = []
    for dt in (0.04, 0.02):
        num = jaxves.Numerics(n=16, dt=dt, switch_window=0.0)
        dense = jaxves.solve(start16, phys, pulses.dc(), 1.5, num, jaxves.SaveAt(ts=ts, frames=ts))
        landed = [jaxves.solve(start16, phys, pulses.dc(), t, num, jaxves.SaveAt(frames=[t])) for t in ts]
        # compared at equal arclength: the runs relabel their nodes at different times
        for i, s in enumerate(landed):
            a = jaxves.geometry.resample(jaxves.Shape(dense.frames["r"][i], dense.frames["z"][i]), dense.frames["tmp"][i])
            b = jaxves.geometry.resample(jaxves.Shape(s.frames["r"][0], s.frames["z"][0]), s.frames["tmp"][0])
            errors.append(max(float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
                              for x, y in ((a[0].r, b[0].r), (a[0].z, b[0].z), (a[1], b[1]))))
        np.testing.assert_allclose(dense.ys["aspect_ratio"],
                                   [float(jaxves.geometry.aspect_ratio(jaxves.Shape(dense.frames["r"][i],
                                                                                    dense.frames["z"][i])))
                                    for i in range(ts.size)], atol=1e-13)
    coarse, fine = max(errors[:2]), max(errors[2:])
    assert fine < 1e-4
    assert np.log2(coarse / fine) > 1.7, errors


def test_status_per_member_under_vmap(start16):
    num = jaxves.Numerics(n=16, dt=0.05, max_area_drift=1e-3, max_volume_drift=1e-3)
    pulse = pulses.dc()
    n_steps = jaxves.plan_steps(pulse, 4.0, num)
    ts = jnp.linspace(0.0, 4.0, 9)
    sols = jax.vmap(lambda b: jaxves.solve(start16, jaxves.Physics(beta=b), pulse, 4.0, num,
                                           jaxves.SaveAt(ts=ts), n_steps=n_steps))(jnp.array([2.0, 400.0]))
    assert sols.status.shape == (2,)
    assert int(sols.status[0]) == 0 and np.isnan(float(sols.fail_time[0]))
    assert int(sols.status[1]) != 0 and 0 < float(sols.fail_time[1]) < 4.0
    failed = np.asarray(sols.ys["aspect_ratio"][1])
    after = np.asarray(ts) > float(sols.fail_time[1])
    assert np.all(np.isnan(failed[after])) and np.all(np.isfinite(failed[~after]))
    assert np.all(np.isfinite(np.asarray(sols.ys["aspect_ratio"][0])))
    one = jax.tree.map(lambda x: x[1], sols)
    assert "stopped at t =" in one.message and not one.ok
    with pytest.raises(Exception, match="went unstable"):
        jaxves.solve(start16, jaxves.Physics(beta=400.0), pulse, 4.0, num, throw=True)


def test_viscosity_ratio_follows_the_physics_through_every_entry_point(start16, tmp_path):
    """lam = 2 gives one answer through solve, a traced lam, simulate, sweep and design; the lam = 1
    shortcut (no double layer) is taken only for a concrete lam == 1 (the old trap: trajectory's
    unit_viscosity_ratio=True default silently dropped the double layer at lam != 1)."""
    pulse = pulses.unipolar(1.0)
    phys = jaxves.Physics(beta=2.0, lam=2.0)
    assert not make_step(phys, NUM).unit_viscosity_ratio
    assert make_step(jaxves.Physics(lam=1.0), NUM).unit_viscosity_ratio
    jax.jit(lambda lam: assert_general(make_step(jaxves.Physics(lam=lam), NUM)))(1.0)

    ref = float(jaxves.solve(start16, phys, pulse, T_END, NUM).ys["aspect_ratio"][-1])
    unit = float(jaxves.solve(start16, jaxves.Physics(beta=2.0), pulse, T_END, NUM).ys["aspect_ratio"][-1])
    assert abs(ref - unit) > 1e-3  # lam matters at this resolution and time
    traced = jax.jit(lambda lam: jaxves.solve(start16, jaxves.Physics(beta=2.0, lam=lam), pulse, T_END, NUM,
                                              n_steps=jaxves.plan_steps(pulse, T_END, NUM)).ys["aspect_ratio"][-1])
    np.testing.assert_allclose(traced(2.0), ref, atol=1e-12)
    np.testing.assert_allclose(traced(1.0), unit, atol=1e-12)  # the general path at lam = 1 is exact too

    res = jaxves.simulate(start16, phys, pulse, T_END, NUM)
    np.testing.assert_allclose(res.aspect_ratio[-1], ref, atol=1e-12)

    exp = design.experiment(phys, pulse, T_END, NUM, shape=start16)
    np.testing.assert_allclose(design.final_aspect_ratio(exp.run(phys, pulse)), ref, atol=1e-12)

    ds = sweep.run_sweep(phys, lambda: pulses.unipolar(1.0), {"beta": [2.0]}, T_END, NUM,
                         str(tmp_path / "lam2.nc"), shape=start16)
    np.testing.assert_allclose(float(ds["final_aspect_ratio"].values.ravel()[0]), ref, atol=1e-10)


def assert_general(stepper):
    assert not stepper.unit_viscosity_ratio
    return 0.0


def test_bad_saveat_and_n_steps_rejected_before_compile(start16):
    phys = jaxves.Physics()
    with pytest.raises(ValueError, match="saveat.ts"):
        jaxves.solve(start16, phys, pulses.dc(), 1.0, NUM, jaxves.SaveAt(ts=[0.5, 0.2]))
    with pytest.raises(ValueError, match="saveat.frames"):
        jaxves.solve(start16, phys, pulses.dc(), 1.0, NUM, jaxves.SaveAt(frames=[2.0]))
    with pytest.raises(ValueError, match="n_steps"):
        jaxves.solve(start16, phys, pulses.unipolar(0.5), 1.0, NUM, n_steps=(10,))
    with pytest.raises(TypeError, match="saveat"):
        jaxves.solve(start16, phys, pulses.dc(), 1.0, NUM, saveat=[1.0])
    with pytest.raises(ValueError, match="t_end"):
        jaxves.solve(start16, phys, pulses.dc(), -1.0, NUM)
