"""Dynamics: relaxation, conservation, convergence orders, failure handling (small n)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxves
from jaxves import geometry, integrate, pulses
from jaxves.shapes import stress_free_shape


@pytest.fixture(scope="module")
def start16():
    return geometry.with_resolution(stress_free_shape(0.9, "prolate", n=32), 16)


def test_relaxation_lowers_energy_to_the_stress_free_minimum():
    """Without field a spheroid relaxes: E_b decreases monotonically to the minimum at its reduced volume."""
    s = geometry.spheroid(1.9621767448508876, 32)  # reduced volume 0.9
    phys = jaxves.Physics(nu=0.9, chi=1.0, beta=0.0, sigma_r=0.1)
    res = jaxves.simulate(s, phys, pulses.dc(), 4.0, jaxves.Numerics(n=32, dt=0.025), save_every=1.0)
    e = np.asarray(res.energy)
    assert np.all(np.diff(e) <= 1e-12)
    nu_end = float(geometry.reduced_volume(res.shape_at(-1)))
    e_min = float(stress_free_shape(nu_end, "prolate", n=32).bending_energy())
    # the spheroid starts 0.028 above the minimum; after 4 bending times it reaches it to within the
    # n = 32 quadrature error of the energy (Gauss-Bonnet is off by 3e-5 at n = 32 for an aspect-2 spheroid)
    assert e[0] - e_min > 0.02
    assert abs(e[-1] - e_min) < 5e-5
    assert abs(float(res.area[-1] / res.area[0]) - 1) < 2e-4  # the fast initial transient is not resolved by dt


def test_dc_beta2_short_run_conserves_and_deforms_oblate():
    """n = 32 resolves the oblate shape (AR ~ 0.5) of this case; n = 16 drifts by 3e-4 in volume."""
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    start = stress_free_shape(0.9, "prolate", n=32)
    res = jaxves.simulate(start, phys, pulses.dc(), 4.0, jaxves.Numerics(n=32, dt=0.05), save_every=0.5)
    assert res.ok and res.sequence == "PO"  # the seed's DC beta=2 case: prolate -> oblate by t ~ 2.5
    assert float(res.aspect_ratio[-1]) < 0.8
    assert np.max(np.abs(np.asarray(res.area) / float(res.area[0]) - 1)) < 5e-5
    assert np.max(np.abs(np.asarray(res.volume) / float(res.volume[0]) - 1)) < 5e-5
    # TMP at the north pole charges toward Schwan's 1.5 (1 - exp(-t/t_m)) scale, positive at the north pole
    assert 0 < float(res.tmp_pole[-1]) < 1.5


def test_simulate_and_pure_solve_agree(start16):
    """simulate (host chunks) and jit(solve) run the same core: per-step scalars and frames agree."""
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    num = jaxves.Numerics(n=16, dt=0.05)
    pulse = pulses.unipolar(1.0)
    res = jaxves.simulate(start16, phys, pulse, 2.0, num, save_every=0.5, frames_per_chunk=2)
    n_steps = jaxves.plan_steps(pulse, 2.0, num)
    sol = jax.jit(lambda p: jaxves.solve(start16, p, pulse, 2.0, num, jaxves.SaveAt(frames=res.frame_t, steps=True),
                                         n_steps=n_steps))(phys)
    np.testing.assert_allclose(sol.state.r, res.shapes[-1, 0], atol=1e-12)
    np.testing.assert_allclose(sol.steps["aspect_ratio"], res.aspect_ratio[1:], atol=1e-12)
    np.testing.assert_allclose(sol.frames["z"], res.shapes[:, 1], atol=1e-12)
    np.testing.assert_allclose(res.frame_t, np.arange(5) * 0.5, atol=0)  # frames at the exact times


@pytest.mark.parametrize("scheme,order", [("sbdf1", 1.0), ("sbdf2", 2.0)])
def test_temporal_convergence_order(start16, scheme, order):
    """Self-convergence of the final shape under dt -> dt/2 -> dt/4: slope within 0.3 of the nominal order.

    Compared at equal arclength (geometry.resample): the nodes are relabelled
    when their spacing becomes uneven, at times that depend on dt, so node
    values of two runs can belong to different parametrisations of one curve.
    """
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    finals = []
    for dt in (0.04, 0.02, 0.01):  # to t = 2: the graded first steps (19 dt) and equal steps after them
        res = jaxves.simulate(start16, phys, pulses.dc(), 2.0, jaxves.Numerics(n=16, dt=dt, scheme=scheme), save_every=2.0)
        shape, tmp = geometry.resample(jaxves.Shape(res.shapes[-1, 0], res.shapes[-1, 1]), res.tmp[-1])
        finals.append(np.concatenate([shape.r, shape.z, tmp]))
    e1 = np.max(np.abs(finals[0] - finals[1]))
    e2 = np.max(np.abs(finals[1] - finals[2]))
    slope = np.log2(e1 / e2)
    assert abs(slope - order) < 0.3, (e1, e2, slope)


def test_unstable_run_stops_with_message_and_keeps_results(start16):
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=400.0, sigma_r=0.1)
    num = jaxves.Numerics(n=16, dt=0.05, max_area_drift=1e-3, max_volume_drift=1e-3)
    with pytest.raises(jaxves.SimulationError) as info:
        jaxves.simulate(start16, phys, pulses.dc(), 4.0, num, save_every=0.5)
    partial = info.value.result
    assert partial.status != 0 and "stopped at t =" in partial.message
    assert np.isfinite(partial.fail_time) and 0 < partial.fail_time <= 4.0
    assert np.all(np.isfinite(partial.aspect_ratio)) and float(partial.t[-1]) < partial.fail_time
    res = jaxves.simulate(start16, phys, pulses.dc(), 4.0, num, save_every=0.5, throw=False)
    assert res.status == partial.status


def test_bad_inputs_rejected_before_compile(start16):
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    with pytest.raises(ValueError, match="t_end"):
        jaxves.simulate(start16, phys, pulses.dc(), -1.0)
    with pytest.raises(ValueError, match="chi"):
        jaxves.Physics(nu=0.9, chi=-0.1, beta=2.0, sigma_r=0.1)
    with pytest.raises(ValueError, match="nu"):
        jaxves.Physics(nu=1.2, chi=0.1, beta=2.0, sigma_r=0.1)
    with pytest.raises(ValueError, match="scheme"):
        jaxves.Numerics(scheme="rk4")
    with pytest.raises(ValueError, match="n = 10"):
        jaxves.Numerics(n=10)
    with pytest.raises(TypeError, match="float64"):
        geometry.Shape(np.zeros(17, dtype=np.float32), np.zeros(17, dtype=np.float32))


def test_field_free_shortcut_matches_general_path(start16):
    """With the field off and phi_m = 0 the electric solve is skipped; a vanishing field through the full path agrees."""
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    num = jaxves.Numerics(n=16, dt=0.05)
    state = integrate.initial_state(start16)
    stepper = integrate.make_step(phys, num)
    step = jax.jit(lambda lv: stepper(state, 0.05, lv)[0])
    skipped, general = step(0.0), step(1e-150)
    np.testing.assert_allclose(skipped.r, general.r, atol=1e-14)
    np.testing.assert_allclose(skipped.z, general.z, atol=1e-14)
    assert float(jnp.max(jnp.abs(general.phi))) < 1e-140


def test_mirror_symmetric_path_matches_general_path(start16):
    """symmetry='mirror' (half the kernel rows, symmetrised state, the Stokes system restricted to symmetric
    solutions: integrate._mirror_fold) reproduces the general path through a
    reversal and switch-off; 'auto' picks it for a symmetric start and not for a shifted one."""
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    pulse = pulses.bipolar(3.0, 3.0)
    runs = {sym: jaxves.simulate(start16, phys, pulse, 8.0, jaxves.Numerics(n=16, dt=0.1, symmetry=sym))
            for sym in ("none", "mirror")}
    general, mirror = runs["none"], runs["mirror"]
    assert general.metadata["symmetry"] == "none" and mirror.metadata["symmetry"] == "mirror"
    # round-off of the two paths (~1e-13 measured) amplified over 120 steps, far below any physical change
    np.testing.assert_allclose(mirror.aspect_ratio, general.aspect_ratio, atol=1e-10)
    np.testing.assert_allclose(mirror.shapes, general.shapes, atol=1e-10)
    np.testing.assert_allclose(mirror.tmp, general.tmp, atol=1e-10)
    assert np.max(np.abs(mirror.shapes[1:, 1] + mirror.shapes[1:, 1, ::-1])) == 0.0  # z exactly odd after a step

    shifted = geometry.Shape(start16.r, start16.z + 0.05)
    num = jaxves.Numerics(n=16, dt=0.1)
    assert integrate.resolve_symmetry(start16, num).symmetry == "mirror"
    assert integrate.resolve_symmetry(shifted, num).symmetry == "none"
    with pytest.raises(ValueError, match="symmetry = 'mirror'"):
        jaxves.simulate(shifted, phys, pulse, 8.0, jaxves.Numerics(n=16, dt=0.1, symmetry="mirror"))
    with pytest.raises(ValueError, match="symmetry"):
        jaxves.Numerics(symmetry="up-down")
