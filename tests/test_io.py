"""jaxves.io: a Result and its inputs round-trip exactly through one NetCDF file, written atomically."""
import dataclasses
import importlib
import os

import numpy as np
import pytest

import jaxves
from jaxves import io, pulses, units
from jaxves.diagnostics import Result

# the same numerics and physics as tests/test_cli.py and tests/test_plot.py: one compile per pytest process
NUMERICS = dict(n=16, dt=0.05)
PHYSICS = dict(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1, lam=1.0, eps_r=1.0)
T_END, SAVE_EVERY, FRAMES_PER_CHUNK = 1.0, 0.1, 1


def small_run(pulse):
    return jaxves.simulate(None, jaxves.Physics(**PHYSICS), pulse, T_END, jaxves.Numerics(**NUMERICS),
                           save_every=SAVE_EVERY, frames_per_chunk=FRAMES_PER_CHUNK)


def assert_results_equal(a: Result, b: Result):
    for f in dataclasses.fields(Result):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or hasattr(x, "shape"):
            x, y = np.asarray(x), np.asarray(y)
            assert x.dtype == y.dtype, f.name
            assert x.shape == y.shape, f.name
            assert np.array_equal(x, y, equal_nan=True), f.name
        elif isinstance(x, float) and np.isnan(x):
            assert isinstance(y, float) and np.isnan(y), f.name
        else:
            assert type(x) is type(y) and x == y, f.name


@pytest.fixture(scope="module")
def run():
    pulse = pulses.bipolar(0.4, 0.4)
    return small_run(pulse), pulse


@pytest.fixture(scope="module")
def saved(run, tmp_path_factory):
    result, pulse = run
    path = tmp_path_factory.mktemp("io") / "bp.nc"
    dim = units.seed_typical()
    io.save(result, path, physics=jaxves.Physics(**PHYSICS), numerics=jaxves.Numerics(**NUMERICS), pulse=pulse,
            preset="up-2tm", dimensional=dim, attrs={"shape_times": [0.0, 0.4, 0.8], "start": "stress-free"})
    return path, result, pulse, dim


def test_round_trip_is_exact(saved):
    path, result, pulse, dim = saved
    loaded, info = io.load(path)
    assert_results_equal(result, loaded)
    assert loaded.sequence == result.sequence and loaded.final_shape_kind == result.final_shape_kind
    assert np.isnan(loaded.tension[0]).all()  # NaN (not computed at t = 0) survives: no fill-value masking


def test_info_describes_the_inputs(saved):
    path, result, pulse, dim = saved
    _, info = io.load(path)
    assert info["format"] == io.FORMAT and info["version"] == jaxves.__version__
    assert info["preset"] == "up-2tm"
    assert info["physics"] == {**PHYSICS, "conductance": 0.0}
    assert jaxves.Physics(**info["physics"]) == jaxves.Physics(**PHYSICS)
    assert jaxves.Numerics(**info["numerics"]) == jaxves.Numerics(**NUMERICS)
    assert info["pulse_description"] == "BP(0.4,0.4)"
    assert info["pulse"].marks() == pulse.marks() == [(0.4, "reversal"), (0.8, "pulse end")]
    assert info["t_end"] == T_END and info["complete"] and info["status"] == 0 and info["message"] == "ok"
    assert info["sequence"] == result.sequence
    assert info["dimensional"] == dim
    assert list(np.atleast_1d(info["attrs"]["shape_times"])) == [0.0, 0.4, 0.8]
    assert info["attrs"]["start"] == "stress-free"
    assert info["created"].endswith("+00:00")


def test_file_is_self_describing(saved):
    import xarray as xr

    path = saved[0]
    ds = xr.load_dataset(path)
    assert set(ds.sizes) == {"t", "frame_t", "node", "coord"}
    assert list(ds.coord.values) == ["r", "z"]
    assert ds.shapes.dims == ("frame_t", "coord", "node")
    for name in io.VARIABLES:
        assert ds[name].attrs["units"] and ds[name].attrs["long_name"], name
    assert ds.tmp.attrs["units"] == "1" and ds.tmp.attrs["jaxves_units"] == "E0 a"
    assert "units of E0 a" in ds.tmp.attrs["long_name"]
    for key in ("Conventions", "jaxves_version", "created", "preset", "physics_beta", "numerics_n", "pulse",
                "pulse_switch_times", "pulse_levels", "t_end", "status", "message", "sequence", "dimensional_E0",
                "dimensional_t_c_s"):
        assert key in ds.attrs, key
    assert oct(os.stat(path).st_mode & 0o777) != oct(0o600)  # not the private mode of a temporary file


def test_xarray_and_cf_xarray_read_time_axes_and_laboratory_units(saved):
    """Time is the coordinate of every series (a plot is against time, not the step index), cf_xarray finds
    the time axis and the time in seconds, and the _si variables are the model's values times the setup's
    scales (the TMP in volts: E0 a, tractions in Pa: eps_e eps0 E0^2, from the DimensionalSetup by hand)."""
    importlib.import_module("cf_xarray")  # registers the .cf accessor of xarray
    import xarray as xr

    path, result, _, dim = saved
    ds = xr.load_dataset(path)
    assert ds.aspect_ratio.dims == ("t",) and "t" in ds.aspect_ratio.coords
    assert np.array_equal(ds.aspect_ratio.coords["t"].values, result.t)
    assert ds.aspect_ratio.cf["time"].name == "t_si" and ds.tmp.cf["T"].name == "frame_t_si"
    assert ds.t_si.attrs["units"] == "s" and ds.frame_t_si.attrs["units"] == "s"
    np.testing.assert_allclose(ds.t_si.values, result.t * dim.a * dim.C_m / dim.sigma_e, rtol=1e-15)
    np.testing.assert_allclose(ds.tmp_si.values, result.tmp * dim.E0 * dim.a, rtol=1e-15)
    assert ds.tmp_pole_si.attrs["units"] == "V" and ds.tau_n_si.attrs["units"] == "Pa"
    np.testing.assert_allclose(ds.tau_n_si.values, result.tau_n * dim.eps_e * units.EPS0 * dim.E0**2, rtol=1e-15)
    np.testing.assert_allclose(ds.shapes_si.values, result.shapes * dim.a, rtol=1e-15)
    assert "aspect_ratio_si" not in ds and "pore_density" not in ds  # dimensionless; no poration
    assert ds.aspect_ratio.sel(t=result.t[3]).item() == result.aspect_ratio[3]


def test_every_output_scale_has_laboratory_units():
    from jaxves import outputs

    for field in (outputs.TIME,) + outputs.SCALARS + outputs.NODES:
        assert field.units == "1" or field.units in outputs.LAB_UNITS, field


def test_file_without_setup_has_no_laboratory_variables(run, tmp_path):
    import xarray as xr

    result, pulse = run
    path = io.save(result, tmp_path / "plain.nc", physics=jaxves.Physics(**PHYSICS),
                   numerics=jaxves.Numerics(**NUMERICS), pulse=pulse)
    ds = xr.load_dataset(path)
    assert not [name for name in ds.variables if name.endswith(io.LAB_SUFFIX)]
    importlib.import_module("cf_xarray")  # registers the .cf accessor of xarray

    assert ds.aspect_ratio.cf["T"].name == "t" and ds.t.attrs["units"] == "1"  # time in t_c: dimensionless


def test_dc_pulse_and_failed_status_round_trip(run, tmp_path):
    result, _ = run
    failed = dataclasses.replace(result, status=2, fail_time=0.75,
                                 message="stopped at t = 0.75: area drift above numerics.max_area_drift")
    path = tmp_path / "dc.nc"
    io.save(failed, path, physics=jaxves.Physics(**PHYSICS), numerics=jaxves.Numerics(**NUMERICS), pulse=pulses.dc())
    loaded, info = io.load(path)
    assert_results_equal(failed, loaded)
    assert info["pulse"].switch_times.shape == (0,) and info["pulse"].marks() == []
    assert info["preset"] is None and info["dimensional"] is None
    assert not info["complete"] and info["status"] == 2


def test_write_is_atomic(saved, tmp_path, monkeypatch):
    import xarray as xr

    path, result, pulse, _ = saved
    target = tmp_path / "keep.nc"
    kwargs = dict(physics=jaxves.Physics(**PHYSICS), numerics=jaxves.Numerics(**NUMERICS), pulse=pulse)
    io.save(result, target, **kwargs)
    before = target.read_bytes()

    def interrupted(self, tmp, *args, **kw):
        with open(tmp, "wb") as f:
            f.write(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(xr.Dataset, "to_netcdf", interrupted)
    with pytest.raises(KeyboardInterrupt):
        io.save(result, target, **kwargs)
    assert target.read_bytes() == before  # the old file is intact ...
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.nc"]  # ... and no temporary file is left
    monkeypatch.undo()
    assert_results_equal(io.load(target)[0], result)


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        io.load(tmp_path / "missing.nc")
    import xarray as xr

    other = tmp_path / "other.nc"
    xr.Dataset({"x": ("i", np.arange(3.0))}).to_netcdf(other)
    with pytest.raises(ValueError, match="not a jaxves result"):
        io.load(other)
