"""Save and load simulation results as self-describing NetCDF files (through xarray).

One file holds a :class:`jaxves.diagnostics.Result` and everything needed to
interpret or redraw it: the physical and numerical parameters, the pulse, the
run's status and transition sequence, and the dimensional setup when there is
one.

Layout (CF-1.10: ``xarray`` and ``cf_xarray`` read the time axes and units without help)
------
Dimensions and their coordinates: ``t`` (the time of every step, from t = 0),
``frame_t`` (the time of every saved frame), ``node`` (n + 1 nodes from the
north pole to the south pole) and ``coord`` = ["r", "z"]; so
``ds.aspect_ratio.plot()`` draws against time.

Per step: the scalars of ``jaxves.outputs.SCALARS`` (aspect_ratio, ..., pore_current).
Per frame: shapes (frame_t, coord, node) and the node fields of ``jaxves.outputs.NODES``
(tmp, tension, tau_n, tau_t, log_pores).
Every variable carries ``units`` = '1' (the model is dimensionless), a ``long_name``
that names its scale, and the scale itself as ``jaxves_units`` (t_c = a C_m / sigma_e,
a, E0 a, ...); the time coordinates carry ``axis`` = 'T' (with a setup, their copies in seconds do).
Laboratory units, with a DimensionalSetup: every variable with a physical scale
again as ``<name>_si`` in SI (UDUNITS spelling, ``outputs.LAB_UNITS``): the
coordinates t_si and frame_t_si [s] (standard_name 'time', axis 'T'), tmp_pole_si and tmp_si
[V], level_si [V m-1], shapes_si [m], area_si [m2], tension_si [N m-1], tau_n_si
and tau_t_si [Pa], energy_si [J], pore_conductance_si [S], pore_current_si [A].
With poration: pore_density (frame_t, node) [m-2].

Global attributes: format, Conventions, jaxves_version, jax_version, created (ISO 8601, UTC), title,
preset, physics_<name> for each scalar Physics field, poration (JSON of the
dimensionless jaxves.Poration parameters, '' without poration), numerics_<name> for each
Numerics field, pulse (its ``describe()``), pulse_kind, pulse_switch_times,
pulse_levels, pulse_rise_time, t_end, t_reached, complete, status, fail_time,
message, peak_resolution / peak_time / warning (the largest curvature x node spacing, when, and
the warning where the shape sharpened to about one node spacing), sequence, final_shape_kind, result_metadata (JSON of
``Result.metadata``), dimensional_<field> plus the derived scales
dimensional_t_c_s / dimensional_potential_scale_V when a DimensionalSetup is
given, and any extra attributes passed to :func:`save`.

Sweep files
-----------
A batched sweep (jaxves.sweep) is one file of format ``jaxves-sweep-1``
(:func:`load_sweep`, :func:`as_grid`): dimensions ``member``, ``time`` (the
subsampled series) and ``node``. Per member (``done`` = 1 once computed; NaN /
"" before): the grid parameters as coordinates (e.g. ``beta(member)``), the
scalars of ``SWEEP_SCALARS`` (status, fail_time, t_reached, final and minimum
aspect and pole-to-pole ratios, drifts, steps, ...), the strings of
``SWEEP_STRINGS`` (the transition sequences, final_kind, pulse),
``aspect_ratio_series`` / ``pole_ratio_series`` (member, time): the ratios
linearly interpolated onto the common ``time`` grid (NaN after a failure), and
``final_r``, ``final_z`` (member, node): the final shape. Global attributes
record the base physics, numerics, t_end, the grid, the batching, the device
count, a ``fingerprint`` of everything that determines the results and the
``engine_hash`` of the solver's source (checked when a sweep resumes).

Writes are atomic (:func:`write_atomic`, for both kinds): the file is written
to a temporary name in the same folder and moved into place with
``os.replace``, so an interrupted write never leaves a truncated file behind (a
reader sees the old file or the new one). A sweep rewrites its whole file
after every chunk this way: appending to NetCDF in place can leave a truncated
file when a run is killed mid-write, while a rewrite of a sweep-sized file (a
few MB) costs milliseconds.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import os

import jax
import numpy as np
import pandas as pd
import xarray as xr

from . import outputs, pulses, waveforms
from ._atomic import replace_atomically
from .config import FIELD_TYPES, NUMERICS_FIELDS, PHYSICS_FIELDS
from .diagnostics import Result
from .units import DimensionalSetup

__all__ = ["FORMAT", "VARIABLES", "save", "load", "to_dataset", "from_dataset", "write_atomic",
           "SWEEP_FORMAT", "SWEEP_SCALARS", "SWEEP_STRINGS", "sweep_dataset", "load_sweep", "as_grid"]

#: value of the ``format`` global attribute of a run's file
FORMAT = "jaxves-result-2"
#: formats :func:`load` reads (1: the same variables on index dimensions step / frame, without CF attributes)
READABLE_FORMATS = ("jaxves-result-1", FORMAT)
#: value of the ``format`` global attribute of a sweep's file
SWEEP_FORMAT = "jaxves-sweep-1"

#: the CF conventions the files follow
CONVENTIONS = "CF-1.10"
#: the time coordinates of a run's file: the step times and the frame times
TIME_COORDS = ("t", "frame_t")
#: suffix of the laboratory-unit copy of a variable (files with a DimensionalSetup)
LAB_SUFFIX = "_si"


def _variables() -> dict:
    """{name: (dims, model units, long_name)} of a run's file, from the one declaration of the outputs."""
    per_step = {f.name: (("t",), f.units, f.description) for f in (outputs.TIME,) + outputs.SCALARS}
    r = outputs.FIELDS["r"]
    per_frame = {"frame_t": (("frame_t",), outputs.TIME.units, "time of the saved frame"),
                 "shapes": (("frame_t", "coord", "node"), r.units, "generating curve (r, z) from the north pole to "
                                                                     "the south pole")}
    per_frame.update({f.name: (("frame_t", "node"), f.units, f.description)
                      for f in outputs.NODES if f.name not in ("r", "z")})
    return {**per_step, **per_frame}


#: the variables of a run's file: {name: (dims, model units, long_name)} (``jaxves.outputs``)
VARIABLES = _variables()
_BOOLEAN_NUMERICS = {name for name in NUMERICS_FIELDS if FIELD_TYPES[name] is bool}


def cf_attrs(units: str, long_name: str) -> dict:
    """CF attributes of a variable in the model's units: units '1' (the model is dimensionless) and the
    scale it is measured in as ``jaxves_units`` (e.g. 'E0 a'), named in the long_name too."""
    if units == "1":
        return {"units": "1", "long_name": long_name}
    return {"units": "1", "long_name": f"{long_name} [units of {units}]", "jaxves_units": units}


def _time_attrs(long_name: str, axis: bool) -> dict:
    return {**cf_attrs(outputs.TIME.units, long_name), **({"axis": "T"} if axis else {})}


def _lab_variables(result, dimensional, poration) -> tuple:
    """(coords, data) in laboratory units: every variable with a scale in ``outputs.LAB_UNITS`` times its
    factor for ``dimensional`` (name + LAB_SUFFIX), and the pore density N0 exp(log_pores) [m-2]."""
    coords, data = {}, {}
    if dimensional is not None:
        for name, (dims, units, long_name) in VARIABLES.items():
            if units not in outputs.LAB_UNITS:
                continue
            si, factor = outputs.LAB_UNITS[units]
            attrs = {"units": si, "long_name": long_name}
            values = np.asarray(getattr(result, name)) * factor(dimensional)
            if name in TIME_COORDS:
                coords[name + LAB_SUFFIX] = (dims, values, {**attrs, "standard_name": "time", "axis": "T"})
            else:
                data[name + LAB_SUFFIX] = xr.Variable(dims, values, attrs=attrs)
    if poration is not None:
        data["pore_density"] = xr.Variable(
            VARIABLES["log_pores"][0], poration.resting_density * np.exp(np.asarray(result.log_pores)),
            attrs={"units": "m-2", "long_name": "pore density N = N0 exp(log_pores)"})
    return coords, data


def _fields(obj) -> dict:
    """{name: value} of a dataclass / equinox Module's fields."""
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _attr_value(value):
    """A value netCDF can store as an attribute (bool -> int, None -> '')."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, (int, np.integer)):
        return np.int64(value)
    if isinstance(value, (float, np.floating)):
        return np.float64(value)
    if isinstance(value, str):
        return value
    arr = np.asarray(value)
    if arr.dtype.kind in "biuf":
        return arr.astype(np.float64) if arr.dtype.kind == "f" else arr.astype(np.int64)
    return json.dumps(value)


def _float_list(value) -> list:
    return [float(x) for x in np.atleast_1d(np.asarray(value, dtype=np.float64)).ravel()]


def _pulse_attrs(pulse) -> dict:
    """The pulse's global attributes: kind, switch times, levels and rise time of a pulse, or the
    JSON description (``waveforms.to_spec``) of a waveform drive."""
    if isinstance(pulse, waveforms.Drive):
        return {"pulse_kind": pulse.kind, "pulse_spec": json.dumps(waveforms.to_spec(pulse))}
    return {"pulse_kind": pulse.kind,
            "pulse_switch_times": np.asarray(_float_list(pulse.switch_times), dtype=np.float64),
            "pulse_levels": np.asarray(_float_list(pulse.levels), dtype=np.float64),
            "pulse_rise_time": float(pulse.rise_time)}


def to_dataset(result, *, physics, numerics, pulse, preset=None, dimensional=None, attrs=None):
    """The xarray.Dataset that :func:`save` writes (see the module docstring)."""
    from . import __version__

    n_nodes = np.shape(result.shapes)[-1]
    data, coords = {}, {}
    for name, (dims, units, long_name) in VARIABLES.items():
        values = np.asarray(getattr(result, name))
        if name in TIME_COORDS:
            coords[name] = (dims, values, _time_attrs(long_name, axis=dimensional is None))
        else:
            data[name] = xr.Variable(dims, values, attrs=cf_attrs(units, long_name))
    coords["node"] = ("node", np.arange(n_nodes), {"long_name": "node index from the north pole (0) to the south "
                                                                "pole (n)"})
    coords["coord"] = ("coord", np.array(["r", "z"]), {"long_name": "cylindrical coordinate (r radial, z along the "
                                                                    "field)"})
    lab_coords, lab_data = _lab_variables(result, dimensional, physics.poration)
    coords.update(lab_coords)
    data.update(lab_data)
    t = np.asarray(result.t)
    t_reached = float(t[-1]) if t.size else 0.0
    t_end = float(result.metadata.get("t_end", np.nan)) if isinstance(result.metadata, dict) else np.nan
    preset_name = getattr(preset, "name", preset)
    g = {
        "format": FORMAT,
        "Conventions": CONVENTIONS,
        "title": f"jaxves simulation{': ' + preset_name if preset_name else ''} ({pulse.describe()})",
        "jaxves_version": __version__,
        "jax_version": jax.__version__,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "preset": preset_name or "",
    }
    for k in PHYSICS_FIELDS:
        g[f"physics_{k}"] = float(np.asarray(getattr(physics, k)))
    g["poration"] = "" if physics.poration is None else json.dumps(
        {k: float(np.asarray(v)) for k, v in _fields(physics.poration).items()})
    for k, v in _fields(numerics).items():
        g[f"numerics_{k}"] = _attr_value(v)
    g.update({
        "pulse": pulse.describe(),
        **_pulse_attrs(pulse),
        "t_end": t_end,
        "t_reached": t_reached,
        "complete": int(np.isfinite(t_end) and t_reached >= t_end * (1 - 1e-9) and result.status == 0),
        "status": int(result.status),
        "fail_time": float(result.fail_time),
        "message": str(result.message),
        "peak_resolution": float(result.peak_resolution),
        "peak_time": float(result.peak_time),
        "warning": result.warning,
        "sequence": result.sequence,
        "final_shape_kind": result.final_shape_kind if t.size else "",
        "result_metadata": json.dumps(result.metadata),
    })
    if dimensional is not None:
        for k, v in dimensional.to_dict().items():
            if v is not None:
                g[f"dimensional_{k}"] = float(v)
        g["dimensional_t_c_s"] = float(dimensional.t_c)
        g["dimensional_potential_scale_V"] = float(dimensional.potential_scale)
        g["dimensional_beta"] = float(dimensional.beta)
        g["dimensional_chi"] = float(dimensional.chi)
    for k, v in (attrs or {}).items():
        if k in g:
            raise ValueError(f"extra attribute {k!r} would overwrite a standard attribute")
        g[k] = _attr_value(v)
    return xr.Dataset(data, coords=coords, attrs=g)


def save(result, path, *, physics, numerics, pulse, preset=None, dimensional=None, attrs=None):
    """Write ``result`` and its inputs to the NetCDF file ``path`` (atomically).

    Arguments:
        result: jaxves.diagnostics.Result (complete or partial).
        path: destination file (conventionally ``*.nc``); its folder is created if needed.
        physics: the jaxves.Physics of the run; numerics: the jaxves.Numerics;
        pulse: the jaxves.pulses.Pulse.
        preset: preset name (or Preset) the run came from, if any.
        dimensional: jaxves.units.DimensionalSetup, if the run has one.
        attrs: extra global attributes {name: str | number | list} (e.g. the
            initial shape or the shape times of the plots).
    Returns: the path written (str).
    """
    ds = to_dataset(result, physics=physics, numerics=numerics, pulse=pulse, preset=preset,
                    dimensional=dimensional, attrs=attrs)
    return write_atomic(ds, path, encoding={name: {"_FillValue": None} for name in ds.variables
                                            if ds[name].dtype.kind == "f"})


def write_atomic(ds, path, encoding=None) -> str:
    """Write the Dataset ``ds`` to the NetCDF-4 file ``path`` atomically; returns the path (str).

    The data go to a temporary file in the same folder (created if needed),
    which then replaces ``path`` in one step (``os.replace``); on any error,
    Ctrl-C included, the temporary file is removed and ``path`` is untouched.
    """
    return replace_atomically(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4",
                                                             encoding=encoding))


def _get(attrs, key, default=None):
    value = attrs.get(key, default)
    if isinstance(value, np.generic):
        return value.item()
    return value


def from_dataset(ds):
    """(Result, info) from a Dataset written by :func:`to_dataset`; see :func:`load`."""

    a = ds.attrs
    fmt = a.get("format", "")
    if fmt not in READABLE_FORMATS:
        raise ValueError(f"not a jaxves result file (format attribute {fmt!r}, expected one of {READABLE_FORMATS})")
    arrays = {name: np.asarray(ds[name].values) for name in VARIABLES}
    result = Result(**arrays, status=int(_get(a, "status")), fail_time=float(_get(a, "fail_time")),
                    message=str(_get(a, "message")), metadata=json.loads(a["result_metadata"]),
                    peak_resolution=float(a.get("peak_resolution", np.nan)), peak_time=float(a.get("peak_time", np.nan)))
    physics = {k[len("physics_"):]: _get(a, k) for k in a if k.startswith("physics_")}
    numerics = {k[len("numerics_"):]: _get(a, k) for k in a if k.startswith("numerics_")}
    for name in _BOOLEAN_NUMERICS & numerics.keys():  # netCDF attributes store booleans as integers
        numerics[name] = bool(numerics[name])
    if str(a["pulse_kind"]) == waveforms.Drive.kind:
        pulse = waveforms.from_spec(json.loads(a["pulse_spec"]))
    else:
        pulse = pulses.Pulse(np.atleast_1d(np.asarray(a["pulse_switch_times"], dtype=np.float64)),
                             np.atleast_1d(np.asarray(a["pulse_levels"], dtype=np.float64)),
                             float(_get(a, "pulse_rise_time")), str(a["pulse_kind"]))
    dimensional = None
    dim = {k[len("dimensional_"):]: _get(a, k) for k in a if k.startswith("dimensional_")}
    if dim:
        fields = {f.name for f in dataclasses.fields(DimensionalSetup)}
        dimensional = DimensionalSetup(**{k: v for k, v in dim.items() if k in fields})
    standard = {"format", "Conventions", "title", "jaxves_version", "jax_version", "created", "preset", "pulse",
                "pulse_kind", "pulse_spec", "pulse_switch_times", "pulse_levels", "pulse_rise_time", "t_end", "t_reached", "complete",
                "status", "fail_time", "message", "peak_resolution", "peak_time", "warning", "sequence", "final_shape_kind", "result_metadata", "poration"}
    extra = {k: _get(a, k) for k in a
             if k not in standard and not k.startswith(("physics_", "numerics_", "dimensional_"))}
    info = dict(
        format=fmt, title=str(a.get("title", "")), version=str(a.get("jaxves_version", "")),
        jax_version=str(a.get("jax_version", "")),
        created=str(a.get("created", "")), preset=str(a.get("preset", "")) or None,
        physics=physics, numerics=numerics, pulse=pulse, pulse_description=str(a["pulse"]),
        t_end=float(_get(a, "t_end")), t_reached=float(_get(a, "t_reached")),
        complete=bool(_get(a, "complete")), status=int(_get(a, "status")), message=str(a["message"]),
        sequence=str(a.get("sequence", "")), final_shape_kind=str(a.get("final_shape_kind", "")),
        dimensional=dimensional, attrs=extra,
    )
    return result, info


def load(path):
    """Read a file written by :func:`save`.

    Returns (result, info): the Result exactly as it was saved (same arrays,
    status, message and metadata) and a dict with keys format, title, version, jax_version,
    created, preset (name or None), physics (dict of Physics fields), numerics
    (dict of Numerics fields), pulse (a jaxves.pulses.Pulse), pulse_description,
    t_end, t_reached, complete (the run reached t_end without failure), status,
    message, sequence, final_shape_kind, dimensional (DimensionalSetup or None)
    and attrs (the extra attributes given to save).
    Raises FileNotFoundError, or ValueError if the file is not a jaxves result.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such file: {path!r}")
    ds = xr.load_dataset(path, engine="netcdf4")  # eager: the file is closed on return
    return from_dataset(ds)


# ----------------------------------------------------------------------------
# sweep files
# ----------------------------------------------------------------------------
SWEEP_SCALARS = {  # name -> (dtype, fill, units, long_name)
    "done": (np.int8, 0, "1", "1 once the member has been computed"),
    "chunk": (np.int32, -1, "1", "index of the chunk that computed the member (-1: not yet)"),
    "status": (np.int32, -1, "1", "integrator status (0 ok; see the status_messages attribute; -1 not computed)"),
    "fail_time": (np.float64, np.nan, "t_c", "time of the failure (NaN if none)"),
    "t_reached": (np.float64, np.nan, "t_c", "time reached (t_end unless the member failed)"),
    "final_aspect_ratio": (np.float64, np.nan, "1", "final aspect ratio (max z - min z) / (2 max r)"),
    "final_pole_ratio": (np.float64, np.nan, "1", "final pole-to-pole length / maximum diameter"),
    "min_aspect_ratio": (np.float64, np.nan, "1", "minimum over the steps of the aspect ratio"),
    "min_pole_ratio": (np.float64, np.nan, "1", "minimum over the steps of the pole-to-pole ratio"),
    "time_of_min_aspect_ratio": (np.float64, np.nan, "t_c", "time of the minimum aspect ratio"),
    "area_drift": (np.float64, np.nan, "1", "max |A / A0 - 1| over the run"),
    "volume_drift": (np.float64, np.nan, "1", "max |V / V0 - 1| over the run"),
    "peak_resolution": (np.float64, np.nan, "1", "largest curvature x node spacing over the steps (above "
                        "integrate.SHARPENED_LIMIT: the shape sharpened to about one node spacing)"),
    "peak_time": (np.float64, np.nan, "t_c", "time of peak_resolution"),
    "steps": (np.int32, 0, "1", "time steps of the member (without padding)"),
    "dt_max": (np.float64, np.nan, "t_c", "largest time step of the member"),
}
SWEEP_STRINGS = {  # name -> long_name
    "sequence": "prolate/oblate transition sequence of the aspect ratio (hysteresis 1e-3)",
    "sequence_pole": "prolate/oblate transition sequence of the pole-to-pole ratio",
    "final_kind": "final shape: 'prolate' (aspect ratio >= 1) or 'oblate'",
    "pulse": "pulse of the member (Pulse.describe())",
}


def sweep_dataset(store: dict, params: dict, series_t, n_nodes: int, attrs: dict):
    """The xarray.Dataset of a sweep file from its per-member arrays ``store`` and grid ``params``."""
    m = len(store["done"])
    data = {}
    for name, (_, _, units, long_name) in SWEEP_SCALARS.items():
        data[name] = xr.Variable(("member",), store[name], attrs=cf_attrs(units, long_name))
    for name, long_name in SWEEP_STRINGS.items():
        data[name] = xr.Variable(("member",), np.asarray(store[name], dtype=object), attrs={"long_name": long_name})
    for name, what in (("aspect_ratio_series", "aspect ratio"), ("pole_ratio_series", "pole-to-pole ratio")):
        data[name] = xr.Variable(("member", "time"), store[name], attrs={
            "units": "1", "long_name": f"{what} interpolated onto the time grid (NaN after a failure)"})
    r = outputs.FIELDS["r"]
    for name in ("final_r", "final_z"):
        data[name] = xr.Variable(("member", "node"), store[name], attrs=cf_attrs(r.units, f"final shape {name[-1]}"))
    coords = {
        "member": ("member", np.arange(m), {"long_name": "member index (C order over the grid)"}),
        "time": ("time", np.asarray(series_t), _time_attrs("time of the subsampled series", axis=True)),
        "node": ("node", np.arange(n_nodes), {"long_name": "node index from the north pole"}),
    }
    for name, values in params.items():
        what = "Physics field" if name in PHYSICS_FIELDS else "pulse parameter (argument of the sweep's pulse function)"
        coords[name] = ("member", values, {"units": "1", "long_name": f"swept {what} {name}"})
    return xr.Dataset(data, coords=coords, attrs={"Conventions": CONVENTIONS, **attrs})


def load_sweep(path):
    """A sweep file as an (in-memory) xarray.Dataset; ValueError if it is not one."""
    path = os.fspath(path)
    ds = xr.load_dataset(path, engine="netcdf4")  # eager: the file is closed on return
    if ds.attrs.get("format") != SWEEP_FORMAT:
        raise ValueError(f"{path} is not a jaxves sweep file (format {ds.attrs.get('format')!r})")
    return ds


def as_grid(ds):
    """A product-grid sweep with the member axis unstacked into one dimension per grid name."""
    names = json.loads(ds.attrs["grid_names"])
    if not json.loads(ds.attrs["grid_shape"]):
        raise ValueError("as_grid needs a product-grid sweep (product=True)")
    axes = [np.asarray(ds.attrs[f"grid_{name}"], dtype=float).reshape(-1) for name in names]
    index = pd.MultiIndex.from_product(axes, names=[f"_{name}" for name in names])
    out = ds.drop_vars(names + ["member"]).assign_coords(xr.Coordinates.from_pandas_multiindex(index, "member"))
    out = out.unstack("member").rename({f"_{name}": name for name in names})
    for name in names:
        out[name].attrs = dict(ds[name].attrs)
    return out.transpose(*names, ...)
