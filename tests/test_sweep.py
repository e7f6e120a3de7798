"""Batched sweeps (jaxves.sweep): batch == one-by-one, sharding, resume, unstable members.

Small and fast: n = 16, t_end = 2, four members (UP widths 0.72 and 0.78
times beta = 1 and an absurd beta = 1e4 that
blows up within a step), chunks of two so every chunk holds a good and a bad
member. One compile each for the lax.map batch, the vmap batch, the unbatched
reference and (in a subprocess, started first so it overlaps) the two-device run.
"""
import importlib
import os
import subprocess
import sys
import textwrap

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import jaxves
from jaxves import cli, integrate, io, pulses, sweep

T_END = 2.0
NUMERICS = jaxves.Numerics(n=16, dt=0.1)
BASE = jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=0.1)
GRID = {"width": np.array([0.72, 0.78]), "beta": np.array([1.0, 1e4])}
COMPARED = ["status", "final_aspect_ratio", "final_pole_ratio", "min_aspect_ratio", "area_drift", "volume_drift",
            "aspect_ratio_series", "pole_ratio_series", "final_r", "final_z", "t_reached", "fail_time"]

SHARDED = textwrap.dedent(f"""
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np, jaxves
    from jaxves import pulses, sweep
    assert len(jax.devices()) == 2, jax.devices()
    sweep.run_sweep(jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=0.1), pulses.unipolar,
                    {{"width": np.array([0.72, 0.78]), "beta": np.array([1.0, 1e4])}}, {T_END},
                    jaxves.Numerics(n=16, dt=0.1), sys_argv_out, chunk_size=2)
""")


@pytest.fixture(scope="module")
def sharded_job(tmp_path_factory):
    """Start the two-device sweep in a subprocess right away (it runs while the other tests compile)."""
    out = str(tmp_path_factory.mktemp("sharded") / "sharded.nc")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    code = f"sys_argv_out = {out!r}\n" + SHARDED
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    yield proc, out
    if proc.poll() is None:
        proc.kill()


@pytest.fixture(scope="module")
def reference(tmp_path_factory, sharded_job):
    path = str(tmp_path_factory.mktemp("sweep") / "ref.nc")
    ds = sweep.run_sweep(BASE, pulses.unipolar, GRID, T_END, NUMERICS, path, chunk_size=2, batching="map")
    return ds, path


def _assert_same(a, b, tol=1e-10):
    for name in COMPARED:
        x, y = np.asarray(a[name].values, dtype=float), np.asarray(b[name].values, dtype=float)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)
        np.testing.assert_allclose(np.nan_to_num(x), np.nan_to_num(y), rtol=0, atol=tol, err_msg=name)
    for name in ("sequence", "sequence_pole", "final_kind"):
        assert list(a[name].values) == list(b[name].values), name


def test_members_and_schedule():
    params, shape = sweep.expand_grid(GRID)
    assert shape == (2, 2)
    np.testing.assert_array_equal(params["width"], [0.72, 0.72, 0.78, 0.78])
    np.testing.assert_array_equal(params["beta"], [1.0, 1e4, 1.0, 1e4])
    pulse = pulses.bipolar(0.3, 0.45)
    for numerics in (jaxves.Numerics(n=16, dt=0.1, switch_start=0.0), NUMERICS):
        dts, levels, restarts, real = sweep.member_schedule(pulse, T_END, numerics, 150)
        ramp = numerics.ramp()
        _, dts_ref, levels_ref = pulse.step_times(T_END, pulse.steps(T_END, 0.1, ramp), ramp)
        assert real == len(dts_ref) == (3 + 5 + 13 if not ramp else len(dts_ref))
        np.testing.assert_array_equal(dts[:real], np.asarray(dts_ref))
        np.testing.assert_array_equal(levels[:real], np.asarray(levels_ref))
        assert np.all(dts[real:] == 0) and abs(dts.sum() - T_END) < 1e-12
        np.testing.assert_array_equal(restarts[:real], pulse.restarts(pulse.steps(T_END, 0.1, ramp)))
        assert restarts.sum() == 3 and not restarts[real:].any()  # one restart per segment
    with pytest.raises(ValueError, match="padded length"):
        sweep.member_schedule(pulse, T_END, NUMERICS, 10)
    with pytest.raises(ValueError):
        sweep.expand_grid({"beta": [1.0, 2.0], "width": [1.0]}, product=False)


def test_batch_equals_one_by_one_and_unstable_member_is_flagged(reference):
    ds, _ = reference
    assert int(ds.attrs["complete"]) == 1 and np.all(ds["done"].values == 1)
    assert ds.attrs["batching"] == "map"
    run = eqx.filter_jit(lambda shape, physics, pulse, n_steps: jaxves.solve(
        shape, physics, pulse, T_END, NUMERICS, jaxves.SaveAt(steps=True), n_steps=n_steps))
    shape = jaxves.initial_shape(0.9, 16)
    for i in range(ds.sizes["member"]):
        beta, width = float(ds["beta"][i]), float(ds["width"][i])
        if beta > 100:  # blows up: flagged with a failure time, frozen at its last good state
            assert int(ds["status"][i]) != integrate.STATUS_OK
            assert 0 < float(ds["fail_time"][i]) <= T_END
            assert np.all(np.isnan(ds["aspect_ratio_series"][i].values[-5:]))
            continue
        assert int(ds["status"][i]) == integrate.STATUS_OK and np.isnan(float(ds["fail_time"][i]))
        pulse = pulses.unipolar(width)
        n_steps = pulse.steps(T_END, NUMERICS.dt, NUMERICS.ramp())
        assert sum(n_steps) == int(ds["steps"][i])
        physics = eqx.tree_at(lambda p: p.beta, BASE, jnp.asarray(beta))
        sol = run(shape, physics, pulse, n_steps)
        state, scalars = sol.state, sol.steps
        assert int(state.status) == 0 and abs(float(state.t) - T_END) < 1e-12
        np.testing.assert_allclose(ds["final_r"][i].values, np.asarray(state.r), rtol=0, atol=1e-10)
        np.testing.assert_allclose(ds["final_z"][i].values, np.asarray(state.z), rtol=0, atol=1e-10)
        ar = np.asarray(scalars["aspect_ratio"]).ravel()
        assert abs(float(ds["final_aspect_ratio"][i]) - ar[-1]) < 1e-10
        assert abs(float(ds["min_aspect_ratio"][i]) - min(ar.min(), float(ds["aspect_ratio_series"][i, 0]))) < 1e-10


def test_vmap_batch_equals_map_batch(reference, tmp_path):
    ds, _ = reference
    points = {"width": np.array([0.72, 0.72]), "beta": np.array([1.0, 1e4])}
    other = sweep.run_sweep(BASE, pulses.unipolar, points, T_END, NUMERICS, str(tmp_path / "vmap.nc"),
                            product=False, chunk_size=2, batching="vmap")
    assert other.attrs["batching"] == "vmap"
    _assert_same(other, ds.isel(member=[0, 1]))


def test_resume_after_interruption(reference, tmp_path):
    ds, _ = reference
    path = str(tmp_path / "resume.nc")

    def stop(info):
        raise KeyboardInterrupt("simulated interruption")

    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(BASE, pulses.unipolar, GRID, T_END, NUMERICS, path, chunk_size=2, on_chunk=stop)
    partial = io.load_sweep(path)
    first = np.nonzero(partial["done"].values == 1)[0]
    assert first.tolist() == [0, 1] and int(partial.attrs["complete"]) == 0
    assert np.all(np.isnan(partial["final_aspect_ratio"].values[2:]))

    seen = []
    sweep.run_sweep(BASE, pulses.unipolar, GRID, T_END, NUMERICS, path, chunk_size=2,
                    on_chunk=lambda info: seen.append(info["members"].tolist()))
    assert seen == [[2, 3]]  # the finished chunk is not recomputed
    final = io.load_sweep(path)
    assert int(final.attrs["complete"]) == 1
    _assert_same(final, ds, tol=0.0)
    assert final["chunk"].values.tolist() == [0, 0, 1, 1]

    seen.clear()  # a complete file: nothing to do
    sweep.run_sweep(BASE, pulses.unipolar, GRID, T_END, NUMERICS, path, chunk_size=2,
                    on_chunk=lambda info: seen.append(info))
    assert seen == []
    with pytest.raises(ValueError, match="different sweep"):
        sweep.run_sweep(BASE, pulses.unipolar, GRID, T_END + 1.0, NUMERICS, path, chunk_size=2)


def test_as_grid(reference):
    ds, _ = reference
    g = io.as_grid(ds)
    assert g["status"].dims == ("width", "beta")
    np.testing.assert_array_equal(g["width"].values, GRID["width"])
    assert g["status"].sel(beta=1.0).values.tolist() == [0, 0]
    assert g["aspect_ratio_series"].dims == ("width", "beta", "time")
    importlib.import_module("cf_xarray")  # registers the .cf accessor of xarray

    assert ds.attrs["Conventions"].startswith("CF-") and g["beta"].attrs["units"] == "1"
    assert "Physics field beta" in g["beta"].attrs["long_name"] and "pulse parameter" in g["width"].attrs["long_name"]
    assert g["aspect_ratio_series"].cf["T"].name == "time" and g["time"].attrs["jaxves_units"] == "t_c"


def test_sharded_two_devices_equals_single_device(reference, sharded_job):
    ds, _ = reference
    proc, out = sharded_job
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stderr[-3000:]
    sharded = io.load_sweep(out)
    assert int(sharded.attrs["n_devices"]) == 2
    _assert_same(sharded, ds, tol=1e-12)


def test_command_line_sweep_equals_the_api_and_draws_the_maps(reference, tmp_path, capsys):
    """`jaxves sweep` over the same members (beta outer, width inner) gives the reference's results."""
    ds, _ = reference
    out, png = tmp_path / "cli.nc", tmp_path / "cli.png"
    rc = cli.main(["sweep", "--pulse", "up", "--beta-range", "1", "1e4", "--nbeta", "2",
                   "--width-range", "0.72", "0.78", "--nwidth", "2", "--n", "16", "--dt", "0.1", "--t-end", str(T_END),
                   "--chunk-size", "2", "--batching", "map", "--devices", "1", "--out", str(out), "--plot", str(png)])
    captured = capsys.readouterr()
    assert rc == 1  # the beta = 1e4 members blow up
    assert f"wrote {out}: 4 members, 2 failed" in captured.out and "4 / 4 members" in captured.err
    assert png.is_file() and png.stat().st_size > 10000
    mine = io.load_sweep(out)
    assert mine.attrs["pulse_label"] == "UP(w)" and int(mine.attrs["numerics_n"]) == 16
    order = [int(np.flatnonzero((ds["beta"].values == b) & (ds["width"].values == w))[0])
             for b, w in zip(mine["beta"].values, mine["width"].values)]
    _assert_same(mine, ds.isel(member=order), tol=1e-12)


def test_error_controlled_members_equal_their_own_runs(tmp_path):
    """numerics.rtol > 0: each member takes its own error-controlled steps (its pulse padded with switches
    after t_end, sweep._stacked_pulses), so it reproduces its own unbatched run: DC (no switch) beside
    UP (one switch) in one chunk; the steps taken and the largest step recorded per member."""
    numerics = jaxves.Numerics(n=16, dt=0.5, rtol=1e-5, atol=1e-5, max_steps=400)

    def make_pulse(width):
        return pulses.dc() if width == 0 else pulses.unipolar(width)

    grid = {"width": np.array([0.0, 0.78])}
    ds = sweep.run_sweep(BASE, make_pulse, grid, T_END, numerics, str(tmp_path / "adaptive.nc"), chunk_size=2)
    shape = jaxves.initial_shape(0.9, 16)
    for i, width in enumerate(grid["width"]):
        sol = jaxves.solve(shape, BASE, make_pulse(width), T_END, numerics, jaxves.SaveAt(steps=True))
        assert int(ds["status"][i]) == 0 and int(ds["steps"][i]) == int(sol.steps_taken)
        np.testing.assert_allclose(ds["final_r"][i].values, np.asarray(sol.state.r), rtol=0, atol=1e-10)
        t = np.asarray(sol.steps["t"])
        # the controller's steps follow its error estimate, a difference of fields ~1e-13 apart in the batch
        # and the single run, so ~1e-13 / atol = 1e-8 relative (1.7e-8 measured in dt)
        assert float(ds["dt_max"][i]) == pytest.approx(np.nanmax(np.diff(np.concatenate([[0.0], t]))), rel=1e-6)
    assert int(ds["steps"][0]) != int(ds["steps"][1])  # the switch-off takes its own steps
    with pytest.raises(ValueError, match="one rise_time"):
        sweep.run_sweep(BASE, lambda width: pulses.unipolar(width, rise_time=width), grid, T_END, numerics,
                        str(tmp_path / "rise.nc"))


def test_members_to_refine_are_the_stopped_and_the_sharpened():
    """refine_stops takes the members that stopped and those that completed with a peak curvature x node
    spacing above integrate.SHARPENED_LIMIT (a file written before the field existed: the stopped ones)."""
    limit = integrate.SHARPENED_LIMIT
    ds = xr.Dataset({"status": ("member", [0, 6, 0, 0]), "fail_time": ("member", [np.nan, 3.0, np.nan, np.nan]),
                     "peak_resolution": ("member", [0.5, 1.3, limit * 1.01, limit * 0.99]),
                     "peak_time": ("member", [1.0, 2.9, 7.5, 4.0])})
    assert list(sweep.needs_refinement(ds)) == [False, True, True, False]
    assert list(sweep.needs_refinement(ds.drop_vars("peak_resolution"))) == [False, True, False, False]
    assert sweep._outcome_of(ds, 1, "n=24") == ("n=24", 6, 3.0)
    assert sweep._outcome_of(ds, 2, "n=24") == ("n=24", sweep.SHARPENED, 7.5)


@pytest.mark.slow  # ~25 s: three compiled sweeps
def test_refine_stops_separates_resolution_limits_from_converged_stops(tmp_path):
    """sweep.refine_stops reruns the stopped members at finer settings in turn: a member stopped by the
    sweep's own limit (here a drift guard of 1e-6) completes at the first level; one that blows up in its
    first step at every level (beta = 1e4) stops at the same time (within 0.05) at both levels: a converged
    stop, drawn as its own category by with_refinements. A completed member marked sharpened (its
    peak_resolution set above the limit) is rerun and completes at the first level."""
    quick = dict(n=16, compile="quick")
    grid = {"beta": np.array([1.0, 1e4, 1.0])}
    ds = sweep.run_sweep(BASE, lambda: pulses.unipolar(0.78), grid, T_END,
                         jaxves.Numerics(dt=0.1, max_area_drift=1e-6, **quick), str(tmp_path / "map.nc"))
    assert np.all(ds["status"].values != 0)
    ds["status"][2], ds["peak_resolution"][2] = 0, 2 * integrate.SHARPENED_LIMIT
    levels = [jaxves.Numerics(dt=0.1, **quick), jaxves.Numerics(dt=0.05, **quick)]
    refined = sweep.refine_stops(ds, BASE, lambda: pulses.unipolar(0.78), T_END, levels,
                                 lambda k, numerics: str(tmp_path / f"level{k}.nc"))
    assert refined[0]["outcome"] == "completed" and refined[0]["level"] == "n=16, dt=0.1"
    assert refined[1]["outcome"] == "converged stop" and len(refined[1]["stops"]) == 3
    (_, _, first), (_, _, second) = refined[1]["stops"][1:]
    assert abs(first - second) <= 0.05
    assert refined[2]["outcome"] == "completed" and refined[2]["stops"][0][1] == sweep.SHARPENED
    both = sweep.with_refinements(ds, refined)
    assert list(both["status"].values) == [0, 0, 0]
    assert list(both["sequence"].values) == [refined[0]["sequence"], "converged stop", refined[2]["sequence"]]
    assert list(ds["status"].values != 0) == [True, True, False]  # the sweep's own dataset is left as it was
