"""Why a run stops: a spatial limit (the shape sharpens to a curvature radius of one node spacing:
STATUS_RESOLUTION, 'increase n') is told apart from a time-step error (STATUS_AREA, 'reduce dt'),
and each remedy works."""
import equinox as eqx
import jax
import numpy as np

import jaxves
from jaxves import integrate, pulses
from jaxves.geometry import Shape

#: member 2074 of benchmarks/random_box.py (chi = 0.0032, beta = 4.9: beta / chi = 1500): its tip
#: sharpens during the pulse
SHARP = jaxves.Physics(nu=0.79396988970039, chi=0.0032356520474650105, beta=4.90519711207639,
                       sigma_r=0.24399953037012875, lam=0.7261569361636592, eps_r=1.3786750751062717)
SHARP_PULSE = pulses.unipolar(0.9612213154308704 * float(SHARP.t_m))


def _run(physics, pulse, t_end, n, dt, saveat=None, **kw):
    return jaxves.solve(jaxves.initial_shape(float(physics.nu), n), physics, pulse, t_end,
                        jaxves.Numerics(n=n, dt=dt, **kw), saveat)


def test_resolution_is_the_curvature_radius_in_node_spacings():
    """A sphere of radius R on n intervals: curvature 1/R, spacing pi R / n, so resolution = pi / n."""
    for n, radius in ((16, 1.0), (32, 0.5)):
        sphere = jaxves.sphere(n)
        shape = Shape(radius * sphere.r, radius * sphere.z)
        np.testing.assert_allclose(float(integrate.resolution(shape)), np.pi / n, rtol=1e-10)
        np.testing.assert_allclose(float(integrate.initial_state(shape).peak_resolution), np.pi / n, rtol=1e-10)


def test_a_sharpening_shape_stops_as_a_spatial_limit_that_n_lifts():
    """The member stops with STATUS_RESOLUTION at n = 16 at dt = 0.05 and 4x finer alike (t = 4.42,
    4.30: a shorter dt does not lift it), and runs through at n = 48 (and at 32, with less margin:
    rounding the parameters to 4 digits stops it there), as the message says."""
    stops = [_run(SHARP, SHARP_PULSE, 6.0, 16, dt) for dt in (0.05, 0.0125)]
    for sol in stops:
        assert int(sol.status) == integrate.STATUS_RESOLUTION and "increase n" in sol.message
        assert 4.0 < float(sol.fail_time) < 4.6
        assert float(integrate.resolution(sol.state.shape)) > integrate.RESOLUTION_LIMIT
        assert float(sol.state.peak_resolution) >= float(integrate.resolution(sol.state.shape))
    frame_ts = np.arange(0.05, 6.0, 0.05)
    sol = _run(SHARP, SHARP_PULSE, 6.0, 48, 0.05, saveat=jaxves.SaveAt(frames=frame_ts))
    assert sol.ok
    # the running peak over the steps (taken on each step's extrapolated shape) is the peak over the shapes
    # saved every step (4 % apart at most: the saved shapes lie 0.05 apart and the peak falls between two)
    saved = [float(integrate.resolution(Shape(r, z))) for r, z in zip(sol.frames["r"], sol.frames["z"])]
    peak = float(sol.state.peak_resolution)
    assert max(saved) <= peak * 1.005 and peak <= 1.04 * max(saved)
    assert abs(float(sol.state.peak_time) - frame_ts[int(np.argmax(saved))]) <= 0.05
    assert bool(sol.warning) == (peak > integrate.SHARPENED_LIMIT)


def test_a_time_step_error_keeps_its_own_message():
    """BP(2 t_m, 2 t_m) at beta = 3 with a short graded window after the reversal (0.2) stops at
    t = 21.75 from a time-step error (benchmarks/results/reversal_steps.md: window 1 completes it),
    with resolution 0.35 there: STATUS_AREA, 'reduce dt'."""
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=3.0, sigma_r=0.1)
    width = 2 * float(physics.t_m)
    sol = _run(physics, pulses.bipolar(width, width), 2 * width + 2, 24, 0.05, switch_window=0.2)
    assert int(sol.status) == integrate.STATUS_AREA and "reduce dt" in sol.message
    assert float(integrate.resolution(sol.state.shape)) < integrate.RESOLUTION_LIMIT


def test_the_status_is_per_member_under_vmap():
    """A batch over beta: the sharpening member gets STATUS_RESOLUTION, the seed-like one completes."""
    numerics = jaxves.Numerics(n=16, dt=0.05)
    shape = jaxves.initial_shape(float(SHARP.nu), 16)
    n_steps = jaxves.plan_steps(SHARP_PULSE, 6.0, numerics)

    def status(beta):
        physics = eqx.tree_at(lambda p: p.beta, SHARP, beta)
        return jaxves.solve(shape, physics, SHARP_PULSE, 6.0, numerics, n_steps=n_steps).status

    np.testing.assert_array_equal(jax.vmap(status)(np.array([float(SHARP.beta), 0.5])), [integrate.STATUS_RESOLUTION, 0])
