"""Batched parameter sweeps: many simulations through one compiled program, saved as they finish.

A sweep runs a set of *members* that differ in any Physics field (beta, chi,
sigma_r, nu, ...) and/or any parameter of the pulse (widths, ratios, ...),
all with the same Numerics (n, dt, scheme), through one jitted
``integrate.trajectory`` mapped over the members, in chunks, and records a
per-member summary in one labelled NetCDF file that is rewritten (atomically)
after every chunk. An interrupted sweep resumes where it stopped.

    import jax; jax.config.update("jax_enable_x64", True)
    import numpy as np, jaxves
    from jaxves import pulses, sweep
    ds = sweep.run_sweep(
        jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=0.1),
        lambda width: pulses.unipolar(width),          # pulse parameters by keyword
        {"beta": np.linspace(0.5, 4, 24), "width": np.linspace(0, 31.5, 24)},
        t_end=44.0, numerics=jaxves.Numerics(n=16, dt=0.1), out_path="phase_up.nc")
    grid = sweep.as_grid(ds)                           # dims (beta, width)
    grid["sequence"].values                            # 'P', 'POP', 'POPO', ...

Members
-------
``grid`` maps names to 1-D arrays. Names that are Physics fields set that
field (everything else comes from ``base_physics``); every other name is
passed by keyword to ``make_pulse`` (a function returning a
``jaxves.pulses.Pulse``; with no pulse parameters it is called with no
arguments). With ``product=True`` (default) the members are the Cartesian
product of the arrays (C order: the last name varies fastest, as
``np.meshgrid(..., indexing="ij")``); with ``product=False`` the arrays have
equal length and are zipped (a list of points). The initial shape is the
stress-free shape of ``branch`` at each member's nu (or a given Shape).

Time steps (why not one ``n_steps`` for all)
--------------------------------------------
``integrate.trajectory`` runs a static number of steps per pulse segment, each
segment with dt = length / steps. Sharing one tuple across pulse widths (taken
from the longest width) would leave the long segments of short pulses with
far larger steps than dt (UP(0) at t_end = 44 and a grid up to 31.5: 125 steps
for the whole run) or, with the per-segment maxima, cost 70 % more steps. A
sweep instead gives every member exactly the steps that a single run would
take, ``pulse.steps(t_end, numerics.dt, numerics.ramp())`` (graded steps
after each switch, then equal steps of at most dt), laid out as per-member arrays of step sizes and levels
(:class:`StepPlan`, an array pytree that stands in for the pulse inside
``trajectory``) and padded at the end with dt = 0 steps, which the integrator
treats as no-ops. All members then share one static step count (the largest
member total, at most ceil(t_end / dt) + number of segments), hence one
compiled program for the whole sweep, and each member's result equals its own
unbatched ``trajectory`` run to round-off (tests/test_sweep.py). Padding
steps still cost a step each (the scan has a static length), so members of
one sweep should need similar step counts.

Every segment starts with graded steps (``Numerics.switch_start``,
``switch_window``), exactly as in a single run.

Batching and devices
--------------------
Inside a chunk the members are mapped with ``jax.vmap`` or ``jax.lax.map``
(``batching``): on CPU one member already keeps a core busy, and vmap is
no faster per member than lax.map (up to 1.5x slower at 8-16 members, several
times slower when the machine is loaded), so ``"auto"`` picks ``lax.map`` on
CPU and ``vmap`` on accelerators (timings in benchmarks/results/sweep.md). With more than one device the chunk is sharded
over a 1-D mesh on the member axis (``jax.sharding.Mesh`` with axis
``"batch"``, inputs placed with ``NamedSharding(mesh, P("batch"))``, the
per-device work under ``jax.shard_map``), so each device maps its own slice;
chunk sizes are rounded up to a multiple of the device count and a short last
chunk is padded with copies of its last member (discarded). On one CPU, host
devices can be forced with ``XLA_FLAGS=--xla_force_host_platform_device_count=K``
(set before importing jax) to use K cores.

Several hosts: start every process with ``jax.distributed.initialize(...)``
(coordinator address, number of processes, process id; automatic on Slurm /
Cloud TPU) before anything else, then call ``run_sweep`` with the same
arguments on every process. ``jax.devices()`` then lists the devices of all
hosts, the mesh spans them, every process builds the same chunk inputs and
contributes its addressable shards (``jax.make_array_from_callback``), the
results are gathered to every process
(``jax.experimental.multihost_utils.process_allgather``) and only process 0
writes the file. The output path must be on a file system that all processes
see (for resuming, every process reads it).

File (NetCDF via xarray; chosen over per-chunk .npz files)
----------------------------------------------------------
One self-describing file, format ``jaxves-sweep-1``: dimensions ``member``,
``time`` (the subsampled series) and ``node``. The whole file is rewritten
after every chunk to a temporary name and moved into place with
``os.replace``: appending to NetCDF in place can leave a truncated file when a
run is killed mid-write, while a rewrite of a sweep-sized file (a few MB)
costs milliseconds and a reader always sees a complete file. Per member
(``done`` = 1 once computed; NaN / "" before):

* the grid parameters as coordinates (e.g. ``beta(member)``, ``width(member)``),
* ``status`` (``integrate.STATUS_*``; 0 ok, messages in the ``status_messages``
  attribute), ``fail_time`` (NaN if ok), ``t_reached``,
* ``sequence`` (transition sequence of the total-height aspect ratio,
  ``diagnostics.transition_sequence``) and ``sequence_pole`` (of the
  pole-to-pole ratio), ``final_kind`` ('prolate' if the final aspect ratio
  is >= 1, else 'oblate'; of the last good state for failed members),
* ``final_aspect_ratio``, ``final_pole_ratio``, ``min_aspect_ratio``,
  ``min_pole_ratio``, ``time_of_min_aspect_ratio``, ``area_drift`` and
  ``volume_drift`` (max |A/A0 - 1|, |V/V0 - 1| over the run),
* ``aspect_ratio_series`` / ``pole_ratio_series`` (member, time): the ratios
  linearly interpolated onto the common ``time`` grid (NaN after a failure),
* ``final_r``, ``final_z`` (member, node): the final shape,
* ``pulse`` (its ``describe()``), ``steps`` (the member's real steps),
  ``dt_max`` (its largest step), ``chunk`` (the chunk that computed it).

Global attributes record the base physics, numerics, t_end, the grid, the
batching, device count, a ``fingerprint`` (hash of everything that
determines the results) and ``engine_hash`` (hash of the solver's source,
:func:`engine_hash`; resuming with a changed solver warns and appends the new
hash). With ``resume=True`` an existing file with the same
fingerprint is continued: members with ``done == 1`` are not recomputed;
a different fingerprint raises ValueError (use another path or resume=False).

A member that goes unstable (integrate's status: NaN, drift, axis crossing)
freezes at its last good state inside the compiled loop and is flagged by its
status; the other members are unaffected.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import hashlib
import json
import math
import os
import sys
import tempfile
import time as _time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import integrate
from ._checks import require_x64
from .config import Numerics, Physics
from .diagnostics import transition_sequence
from .geometry import Shape, area, aspect_ratio, pole_to_pole_ratio, volume, with_resolution

__all__ = [
    "FORMAT",
    "StepPlan",
    "expand_grid",
    "member_schedule",
    "auto_chunk_size",
    "engine_hash",
    "run_sweep",
    "load_sweep",
    "as_grid",
    "phase_map_figure",
    "cli_main",
]

#: value of the ``format`` attribute of sweep files
FORMAT = "jaxves-sweep-1"

PHYSICS_FIELDS = tuple(f.name for f in dataclasses.fields(Physics))
BATCHINGS = ("auto", "map", "vmap")


# ----------------------------------------------------------------------------
# members and their step schedules
# ----------------------------------------------------------------------------
class StepPlan(eqx.Module):
    """Per-step sizes and levels of one member (arrays (steps,)), in the place of a Pulse.

    ``integrate.trajectory`` asks its pulse for ``step_times(t_end, n_steps)``;
    a StepPlan answers with its own arrays (padding steps have dt = 0), so the
    same compiled trajectory runs members with different segment lengths.
    """

    dts: jax.Array
    levels: jax.Array

    def step_times(self, t_end, n_steps, ramp=()):
        t0 = jnp.concatenate([jnp.zeros(self.dts.shape[:-1] + (1,), self.dts.dtype),
                              jnp.cumsum(self.dts, axis=-1)[..., :-1]], axis=-1)
        return t0, self.dts, self.levels


def expand_grid(grid: dict, product: bool = True):
    """Members of a sweep: ({name: array (members,)}, grid shape or None).

    product=True: Cartesian product, C order (last name fastest); product=False:
    the arrays are zipped (equal lengths required).
    """
    if not isinstance(grid, dict) or not grid:
        raise ValueError("grid must be a non-empty dict {name: 1-D array}")
    arrays = {}
    for name, values in grid.items():
        v = np.asarray(values, dtype=np.float64)
        if v.ndim == 0:
            v = v[None]
        if v.ndim != 1 or v.size == 0:
            raise ValueError(f"grid[{name!r}] must be a non-empty 1-D array, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"grid[{name!r}] must be finite")
        arrays[name] = v
    if product:
        shape = tuple(v.size for v in arrays.values())
        mesh = np.meshgrid(*arrays.values(), indexing="ij")
        return {k: m.ravel() for k, m in zip(arrays, mesh)}, shape
    lengths = {v.size for v in arrays.values()}
    if len(lengths) != 1:
        raise ValueError(f"product=False needs grid arrays of equal length, got {[v.size for v in arrays.values()]}")
    return arrays, None


def member_schedule(pulse, t_end: float, numerics: Numerics, length: int | None = None):
    """(dts, levels, real_steps) of one member, padded with dt = 0 steps to ``length``.

    The steps are those of ``integrate.trajectory(..., pulse.steps(t_end, dt,
    ramp), ...)`` with dt and the graded steps after each switch (ramp) from
    ``numerics`` (see ``Numerics.ramp`` and ``jaxves.pulses``).
    """
    ramp = numerics.ramp()
    n_steps = pulse.steps(t_end, numerics.dt, ramp)
    _, dts, lv = (np.asarray(x, dtype=np.float64) for x in pulse.step_times(t_end, n_steps, ramp))
    total = int(dts.size)
    length = total if length is None else int(length)
    if total > length:
        raise ValueError(f"member needs {total} steps, more than the padded length {length}")
    pad = length - total
    return np.concatenate([dts, np.zeros(pad)]), np.concatenate([lv, np.zeros(pad)]), total


def auto_chunk_size(n: int, steps: int, n_devices: int = 1, batching: str = "map",
                    memory_bytes: float | None = None) -> int:
    """Members per chunk: a multiple of n_devices that fits a quarter of the memory.

    Per member, the compiled step holds a few dozen dense (3(n+1))^2 matrices at
    once under vmap (one at a time under lax.map) and the outputs ~6 floats a
    step. lax.map gains nothing from larger chunks, so it uses 8 per device (a
    chunk is also the unit of saving and resuming); vmap up to 64 per device.
    """
    m = 3 * (n + 1)
    per_member = 8.0 * (8 * steps + (48 * m * m if batching == "vmap" else 0))
    if memory_bytes is None:
        memory_bytes = _device_memory_bytes()
    cap = max(1, int(0.25 * memory_bytes / max(n_devices, 1) / per_member))
    per_device = min(cap, 64 if batching == "vmap" else 8)
    return max(1, per_device) * max(n_devices, 1)


def _device_memory_bytes() -> float:
    """Memory of one device (accelerator memory_stats, else the host's available memory)."""
    try:
        stats = jax.devices()[0].memory_stats() or {}
        if stats.get("bytes_limit"):
            return float(stats["bytes_limit"])
    except Exception:  # noqa: BLE001 - not every backend reports memory
        pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return 4e9


# ----------------------------------------------------------------------------
# the compiled batch
# ----------------------------------------------------------------------------
_COMPILED = {}


def _member_run(inputs, numerics, unit):
    """One member: inputs = (r0, z0, physics, dts, levels) -> summary arrays."""
    r0, z0, physics, dts, levels = inputs
    steps = dts.shape[-1]
    state, (sc, _) = integrate.trajectory(Shape(r0, z0), physics,
                                          StepPlan(dts, levels), 0.0, (steps,), numerics,
                                          steps_per_frame=steps, unit_viscosity_ratio=unit, checkpoint=False)
    out = {k: sc[k].reshape(-1) for k in ("t", "aspect_ratio", "pole_ratio", "area", "volume")}
    out.update(status=state.status, fail_time=state.fail_time, t_reached=state.t, r=state.r, z=state.z)
    return out


def _batched_fn(numerics: Numerics, unit: bool, batching: str, devices: tuple):
    """jit(shard_map(map or vmap of one member)) over a 1-D mesh of ``devices`` (cached)."""
    key = (tuple(getattr(numerics, f.name) for f in dataclasses.fields(numerics)), unit, batching,
           tuple(d.id for d in devices))
    if key in _COMPILED:
        return _COMPILED[key]
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    def member(inputs):
        return _member_run(inputs, numerics, unit)

    def local(inputs):
        if batching == "vmap":
            return jax.vmap(member)(inputs)
        return jax.lax.map(member, inputs)

    mesh = Mesh(np.asarray(devices), ("batch",))
    spec = PartitionSpec("batch")
    if len(devices) > 1:
        fn = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(spec,), out_specs=spec, check_vma=False))
    else:
        fn = jax.jit(local)
    entry = (fn, NamedSharding(mesh, spec))
    _COMPILED[key] = entry
    return entry


def _to_devices(tree, sharding, n_devices):
    """Place the chunk inputs on the mesh (every process passes the same full arrays)."""
    if n_devices == 1 and jax.process_count() == 1:
        return tree

    def put(x):
        x = np.asarray(x)
        if jax.process_count() == 1:
            return jax.device_put(x, sharding)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree.map(put, tree)


def _to_host(tree):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree.map(np.asarray, tree)


# ----------------------------------------------------------------------------
# post-processing of one chunk (numpy)
# ----------------------------------------------------------------------------
def _summarise(raw: dict, i: int, init: dict, series_t: np.ndarray) -> dict:
    """Per-member summary from the raw batch output (member i)."""
    t = np.concatenate([[0.0], raw["t"][i]])
    ar = np.concatenate([[init["aspect_ratio"]], raw["aspect_ratio"][i]])
    pr = np.concatenate([[init["pole_ratio"]], raw["pole_ratio"][i]])
    a = np.concatenate([[init["area"]], raw["area"][i]])
    v = np.concatenate([[init["volume"]], raw["volume"][i]])
    keep = np.concatenate([[True], np.diff(t) > 0])  # padding and frozen (failed) steps repeat the state
    t, ar, pr, a, v = t[keep], ar[keep], pr[keep], a[keep], v[keep]
    status = int(raw["status"][i])
    t_reached = float(raw["t_reached"][i])
    ok = np.isfinite(ar)
    arf, prf = ar[ok], pr[ok]
    k_min = int(np.argmin(arf)) if arf.size else 0
    ser_ar = np.interp(series_t, t, ar)
    ser_pr = np.interp(series_t, t, pr)
    late = series_t > t_reached * (1 + 1e-12) + 1e-12
    ser_ar[late] = np.nan
    ser_pr[late] = np.nan
    final_ar = float(arf[-1]) if arf.size else np.nan
    return dict(
        status=status, fail_time=float(raw["fail_time"][i]), t_reached=t_reached,
        sequence=transition_sequence(arf), sequence_pole=transition_sequence(prf),
        final_kind=("prolate" if final_ar >= 1.0 else "oblate") if np.isfinite(final_ar) else "",
        final_aspect_ratio=final_ar, final_pole_ratio=float(prf[-1]) if prf.size else np.nan,
        min_aspect_ratio=float(arf[k_min]) if arf.size else np.nan,
        min_pole_ratio=float(np.min(prf)) if prf.size else np.nan,
        time_of_min_aspect_ratio=float(t[ok][k_min]) if arf.size else np.nan,
        area_drift=float(np.max(np.abs(a / init["area"] - 1.0))),
        volume_drift=float(np.max(np.abs(v / init["volume"] - 1.0))),
        aspect_ratio_series=ser_ar, pole_ratio_series=ser_pr,
        final_r=raw["r"][i], final_z=raw["z"][i])


_SCALARS = {  # name -> (dtype, fill, units, long_name)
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
    "steps": (np.int32, 0, "1", "time steps of the member (without padding)"),
    "dt_max": (np.float64, np.nan, "t_c", "largest time step of the member"),
}
_STRINGS = {
    "sequence": "prolate/oblate transition sequence of the aspect ratio (hysteresis 1e-3)",
    "sequence_pole": "prolate/oblate transition sequence of the pole-to-pole ratio",
    "final_kind": "final shape: 'prolate' (aspect ratio >= 1) or 'oblate'",
    "pulse": "pulse of the member (Pulse.describe())",
}


# ----------------------------------------------------------------------------
# the file
# ----------------------------------------------------------------------------
ENGINE_MODULES = ("config", "geometry", "spectral", "elliptic", "kernels", "quadrature", "electric", "stokes",
                  "membrane", "integrate", "shapes", "pulses", "diagnostics")


def engine_hash() -> str:
    """Hash of the source of the numerical modules (recorded in sweep files; checked on resume)."""
    h = hashlib.sha256()
    folder = os.path.dirname(os.path.abspath(__file__))
    for name in ENGINE_MODULES:
        try:
            with open(os.path.join(folder, f"{name}.py"), "rb") as f:
                h.update(f.read())
        except OSError:
            pass
    return h.hexdigest()[:16]


def _fingerprint(payload: dict) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:32]


def _build_dataset(store: dict, params: dict, series_t, n_nodes, attrs: dict):
    import xarray as xr

    m = len(store["done"])
    data = {}
    for name, (_, _, units, long_name) in _SCALARS.items():
        data[name] = xr.Variable(("member",), store[name], attrs={"units": units, "long_name": long_name})
    for name, long_name in _STRINGS.items():
        data[name] = xr.Variable(("member",), np.asarray(store[name], dtype=object), attrs={"long_name": long_name})
    data["aspect_ratio_series"] = xr.Variable(("member", "time"), store["aspect_ratio_series"], attrs={
        "units": "1", "long_name": "aspect ratio interpolated onto the time grid (NaN after a failure)"})
    data["pole_ratio_series"] = xr.Variable(("member", "time"), store["pole_ratio_series"], attrs={
        "units": "1", "long_name": "pole-to-pole ratio interpolated onto the time grid (NaN after a failure)"})
    data["final_r"] = xr.Variable(("member", "node"), store["final_r"], attrs={"units": "a", "long_name": "final shape r"})
    data["final_z"] = xr.Variable(("member", "node"), store["final_z"], attrs={"units": "a", "long_name": "final shape z"})
    coords = {
        "member": ("member", np.arange(m), {"long_name": "member index (C order over the grid)"}),
        "time": ("time", np.asarray(series_t), {"units": "t_c", "long_name": "time of the subsampled series"}),
        "node": ("node", np.arange(n_nodes), {"long_name": "node index from the north pole"}),
    }
    for name, values in params.items():
        coords[name] = ("member", values, {"long_name": f"swept parameter {name}"})
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _write_atomic(ds, path: str):
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=".nc", dir=folder)
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="netcdf4")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load_sweep(path: str):
    """The sweep file as an (in-memory) xarray.Dataset."""
    import xarray as xr

    with xr.open_dataset(path, engine="netcdf4") as ds:
        ds = ds.load()
    if ds.attrs.get("format") != FORMAT:
        raise ValueError(f"{path} is not a jaxves sweep file (format {ds.attrs.get('format')!r})")
    return ds


def as_grid(ds):
    """A product-grid sweep with the member axis unstacked into one dimension per grid name."""
    names = json.loads(ds.attrs["grid_names"])
    shape = json.loads(ds.attrs["grid_shape"])
    if not shape:
        raise ValueError("as_grid needs a product-grid sweep (product=True)")
    import pandas as pd

    axes = [np.asarray(ds.attrs[f"grid_{name}"], dtype=float).reshape(-1) for name in names]
    import xarray as xr

    index = pd.MultiIndex.from_product(axes, names=[f"_{name}" for name in names])
    out = ds.drop_vars(names + ["member"]).assign_coords(xr.Coordinates.from_pandas_multiindex(index, "member"))
    out = out.unstack("member")
    out = out.rename({f"_{name}": name for name in names})
    return out.transpose(*names, ...)


# ----------------------------------------------------------------------------
# run_sweep
# ----------------------------------------------------------------------------
def run_sweep(base_physics: Physics, make_pulse, grid: dict, t_end: float, numerics: Numerics, out_path: str, *,
              product: bool = True, shape: Shape | None = None, branch: str = "prolate",
              chunk_size: int | None = None, resume: bool = True, max_chunks: int | None = None,
              on_chunk=None, series_dt: float | None = None, batching: str = "auto", devices=None,
              progress: bool = False, attrs: dict | None = None):
    """Run every member of ``grid`` and save the per-member results to ``out_path`` (see the module docstring).

    Arguments:
        base_physics: jaxves.Physics giving every field that ``grid`` does not sweep.
        make_pulse: callable(**pulse_params) -> jaxves.pulses.Pulse; receives the
            grid entries that are not Physics fields (none: called with no arguments).
        grid: {name: 1-D array}; Physics field names or make_pulse keywords.
        t_end: end time of every member. numerics: shared jaxves.Numerics.
        out_path: NetCDF file (created, or continued with resume=True).
        product: Cartesian product of the grid arrays (True) or zip (False).
        shape: initial Shape for every member (resampled to numerics.n); default the
            stress-free shape of ``branch`` at each member's nu.
        chunk_size: members per compiled call (default ``auto_chunk_size``); rounded
            up to a multiple of the device count.
        resume: continue an existing file with the same fingerprint.
        max_chunks: stop after computing this many chunks (the file stays resumable).
        on_chunk: callable(info dict: chunk, members, seconds, done, total) after each
            chunk is saved; an exception from it stops the sweep (file kept).
        series_dt: spacing of the saved aspect-ratio series (default t_end / 176).
        batching: 'map' (jax.lax.map), 'vmap', or 'auto' (map on CPU, vmap otherwise).
        devices: devices of the 1-D mesh (default jax.devices()).
        progress: print a line per chunk to stderr. attrs: extra global attributes.
    Returns:
        xarray.Dataset of the file (all members if it finished, else those done).
    Raises:
        ValueError for bad input or a file from a different sweep; TypeError without float64.
    """
    require_x64()
    if not isinstance(base_physics, Physics):
        raise TypeError("base_physics must be a jaxves.Physics")
    if not isinstance(numerics, Numerics):
        raise TypeError("numerics must be a jaxves.Numerics")
    t_end = float(t_end)
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end = {t_end} must be a finite positive number")
    if batching not in BATCHINGS:
        raise ValueError(f"batching = {batching!r} is not one of {BATCHINGS}")
    devices = tuple(jax.devices() if devices is None else devices)
    if batching == "auto":
        batching = "map" if devices[0].platform == "cpu" else "vmap"
    n_dev = len(devices)

    params, grid_shape = expand_grid(grid, product)
    names = list(params)
    m = len(next(iter(params.values())))
    phys_names = [k for k in names if k in PHYSICS_FIELDS]
    pulse_names = [k for k in names if k not in PHYSICS_FIELDS]

    # physics per member (validated by the Physics constructor on concrete arrays)
    base = {f: np.broadcast_to(np.asarray(getattr(base_physics, f), dtype=np.float64), (m,)).copy()
            for f in PHYSICS_FIELDS}
    for k in phys_names:
        base[k] = params[k]
    physics = Physics(**{k: jnp.asarray(v) for k, v in base.items()})
    unit = bool(np.all(base["lam"] == 1.0))

    # pulses and step schedules per member
    pulse_list = [make_pulse(**{k: float(params[k][i]) for k in pulse_names}) for i in range(m)]
    schedules = [member_schedule(p, t_end, numerics) for p in pulse_list]
    totals = [s[2] for s in schedules]
    length = max(totals)
    dts = np.zeros((m, length))
    levels = np.zeros((m, length))
    for i, (d, lv, total) in enumerate(schedules):
        dts[i, :total], levels[i, :total] = d, lv
    del schedules

    # initial shapes per member
    r0, z0, init = _initial_shapes(shape, branch, base["nu"], numerics.n)
    distinct = np.unique(np.concatenate([r0, z0], axis=1), axis=0)
    numerics = integrate.resolve_symmetry(
        [Shape(row[: numerics.n + 1], row[numerics.n + 1:]) for row in distinct], numerics)

    series_dt = t_end / 176.0 if series_dt is None else float(series_dt)
    series_t = np.linspace(0.0, t_end, int(round(t_end / series_dt)) + 1)
    n_nodes = numerics.n + 1
    numerics_attrs = {f.name: getattr(numerics, f.name) for f in dataclasses.fields(numerics)}
    payload = dict(format=FORMAT, params={k: v.tolist() for k, v in params.items()}, product=product,
                   physics={k: v.tolist() for k, v in base.items()}, numerics=numerics_attrs, t_end=t_end,
                   pulses=[p.describe() for p in pulse_list],
                   schedule=hashlib.sha256(dts.tobytes() + levels.tobytes()).hexdigest(),
                   shapes=hashlib.sha256(r0.tobytes() + z0.tobytes()).hexdigest(), series=series_t.tolist())
    fingerprint = _fingerprint(payload)

    engine = engine_hash()
    store = _empty_store(m, len(series_t), n_nodes)
    store["pulse"] = np.asarray([p.describe() for p in pulse_list], dtype=object)
    store["steps"] = np.asarray(totals, dtype=np.int32)
    store["dt_max"] = dts.max(axis=1)
    if resume and os.path.exists(out_path):
        old = load_sweep(out_path)
        if old.attrs.get("fingerprint") != fingerprint:
            raise ValueError(f"{out_path} holds a different sweep (fingerprint {old.attrs.get('fingerprint')} "
                             f"!= {fingerprint}); use another out_path or resume=False")
        engines = str(old.attrs.get("engine_hash", ""))
        if engine not in engines.split(","):
            import warnings

            if np.any(old["done"].values == 0):
                warnings.warn(f"resuming {out_path} with a changed solver (engine_hash {engine} not in {engines}): "
                              "the members computed before and after the change may differ slightly", stacklevel=2)
            engine = engines + "," + engine if engines else engine
        for name in list(_SCALARS) + list(_STRINGS) + ["aspect_ratio_series", "pole_ratio_series", "final_r", "final_z"]:
            values = old[name].values
            store[name] = values.astype(object) if name in _STRINGS else values.copy()
        for name in _STRINGS:
            store[name] = np.asarray(["" if (isinstance(s, float) or s is None) else str(s) for s in store[name]],
                                     dtype=object)

    if chunk_size is None:
        chunk_size = auto_chunk_size(numerics.n, length, n_dev, batching)
    chunk_size = int(chunk_size)
    if chunk_size < 1:
        raise ValueError(f"chunk_size = {chunk_size} must be >= 1")
    chunk_size = -(-chunk_size // n_dev) * n_dev

    g_attrs = {
        "format": FORMAT, "title": "jaxves parameter sweep", "fingerprint": fingerprint,
        "engine_hash": engine,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "grid_names": json.dumps(names), "grid_shape": json.dumps(list(grid_shape) if grid_shape else []),
        "product": int(product), "t_end": t_end, "steps_per_member": int(length),
        "chunk_size": int(chunk_size), "batching": batching, "n_devices": int(n_dev),
        "platform": devices[0].platform, "branch": branch if shape is None else "given shape",
        "status_messages": json.dumps({str(k): v for k, v in integrate.STATUS_MESSAGES.items()}),
        "pulse_parameters": json.dumps(pulse_names), "physics_parameters": json.dumps(phys_names),
    }
    from . import __version__

    g_attrs["jaxves_version"] = __version__
    for k, v in base.items():
        g_attrs[f"physics_{k}"] = float(getattr(base_physics, k)) if k not in phys_names else "swept"
    for k, v in numerics_attrs.items():
        g_attrs[f"numerics_{k}"] = int(v) if isinstance(v, bool) else v
    for k in names:
        g_attrs[f"grid_{k}"] = np.asarray(grid[k], dtype=np.float64).reshape(-1) if product else params[k]
    g_attrs.update(attrs or {})
    writer = jax.process_index() == 0

    def save():
        if writer:
            g_attrs["updated"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
            g_attrs["complete"] = int(np.all(store["done"] == 1))
            _write_atomic(_build_dataset(store, params, series_t, n_nodes, g_attrs), out_path)

    todo = np.nonzero(store["done"] == 0)[0]
    if not (resume and os.path.exists(out_path)):
        save()
    fn, sharding = _batched_fn(numerics, unit, batching, devices)
    chunk_base = int(store["chunk"].max()) + 1 if m else 0
    computed = 0
    for start in range(0, len(todo), chunk_size):
        if max_chunks is not None and computed >= max_chunks:
            break
        idx = todo[start:start + chunk_size]
        padded = np.concatenate([idx, np.full(chunk_size - len(idx), idx[-1])])
        phys_chunk = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[padded]), physics)
        inputs = (r0[padded], z0[padded], phys_chunk, dts[padded], levels[padded])
        inputs = _to_devices(inputs, sharding, n_dev)
        started = _time.time()
        raw = _to_host(fn(inputs))
        seconds = _time.time() - started
        chunk_id = chunk_base + computed
        for j, i in enumerate(idx):
            summary = _summarise(raw, j, {k: v[i] for k, v in init.items()}, series_t)
            for k, v in summary.items():
                store[k][i] = v
            store["done"][i] = 1
            store["chunk"][i] = chunk_id
        save()
        computed += 1
        done = int(np.sum(store["done"]))
        if progress:
            bad = int(np.sum(store["status"][idx] != 0))
            print(f"[sweep] chunk {chunk_id}: {len(idx)} members in {seconds:.1f} s ({bad} failed); "
                  f"{done}/{m} done", file=sys.stderr, flush=True)
        if on_chunk is not None:
            on_chunk(dict(chunk=chunk_id, members=idx.copy(), seconds=seconds, done=done, total=m))
    return _build_dataset(store, params, series_t, n_nodes, dict(g_attrs, complete=int(np.all(store["done"] == 1))))


def _empty_store(m: int, n_series: int, n_nodes: int) -> dict:
    store = {name: np.full(m, fill, dtype=dtype) for name, (dtype, fill, _, _) in _SCALARS.items()}
    for name in _STRINGS:
        store[name] = np.asarray([""] * m, dtype=object)
    store["aspect_ratio_series"] = np.full((m, n_series), np.nan)
    store["pole_ratio_series"] = np.full((m, n_series), np.nan)
    store["final_r"] = np.full((m, n_nodes), np.nan)
    store["final_z"] = np.full((m, n_nodes), np.nan)
    return store


def _initial_shapes(shape, branch, nus, n):
    """(r0, z0) arrays (members, n+1) and the initial diagnostics per member."""
    m = len(nus)
    if shape is not None:
        if not isinstance(shape, Shape):
            raise TypeError("shape must be a jaxves.Shape or None")
        shapes = {None: with_resolution(shape, n)}
        keys = [None] * m
    else:
        from .shapes import MIN_N, stress_free_shape

        shapes = {}
        keys = [float(nu) for nu in nus]
        for nu in sorted(set(keys)):
            s = stress_free_shape(nu, branch, n=max(n, MIN_N))
            shapes[nu] = with_resolution(s, n)
    diag = {k: dict(aspect_ratio=float(aspect_ratio(s)), pole_ratio=float(pole_to_pole_ratio(s)),
                    area=float(area(s)), volume=float(volume(s))) for k, s in shapes.items()}
    r0 = np.stack([np.asarray(shapes[k].r) for k in keys])
    z0 = np.stack([np.asarray(shapes[k].z) for k in keys])
    init = {q: np.asarray([diag[k][q] for k in keys]) for q in ("aspect_ratio", "pole_ratio", "area", "volume")}
    return r0, z0, init


# ----------------------------------------------------------------------------
# figures
# ----------------------------------------------------------------------------
SEQUENCE_COLOURS = {
    "P": "#4c72b0", "PO": "#dd8452", "POP": "#55a868", "POPO": "#c44e52", "POPOP": "#8172b3",
    "POPOPO": "#937860", "O": "#da8bc3", "OP": "#8c8c8c", "failed": "#000000",
}
KIND_COLOURS = {"prolate": "#4c72b0", "oblate": "#dd8452", "failed": "#000000"}


def _categories(ds, var: str):
    values = np.asarray(ds[var].values, dtype=object)
    status = np.asarray(ds["status"].values)
    out = np.where(status != 0, "failed", values).astype(object)
    return out


def phase_map_figure(ds, var: str = "sequence", x: str | None = None, y: str | None = None, *,
                     x_scale: float = 1.0, x_label: str | None = None, y_label: str | None = None,
                     title: str | None = None, ax=None):
    """Categorical map of ``var`` ('sequence', 'sequence_pole' or 'final_kind') over a 2-D product sweep.

    x, y: grid names on the axes (default: the second and the first grid name);
    x_scale divides the x values (e.g. t_m to plot width / t_m). Failed members
    are drawn black. Returns the matplotlib Axes.
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    names = json.loads(ds.attrs["grid_names"])
    if len(names) != 2:
        raise ValueError(f"phase_map_figure needs a 2-D product sweep, got grid {names}")
    y = names[0] if y is None else y
    x = names[1] if x is None else x
    g = as_grid(ds).transpose(y, x, ...)
    cats = _categories(g, var) if "status" in g else np.asarray(g[var].values, dtype=object)
    cats = np.where(np.asarray(g["done"].values) == 1, cats, "not computed").astype(object)
    palette = dict(KIND_COLOURS if var == "final_kind" else SEQUENCE_COLOURS)
    palette["not computed"] = "#ffffff"
    present = [c for c in sorted(set(cats.ravel()), key=lambda s: (s == "failed", s == "not computed", len(s), s))]
    extra = [c for c in present if c not in palette]
    for k, c in enumerate(extra):
        palette[c] = plt.get_cmap("tab20")(k % 20)
    codes = np.vectorize({c: i for i, c in enumerate(present)}.get)(cats).astype(float)
    cmap = ListedColormap([palette[c] for c in present])
    xs = np.asarray(g[x].values, dtype=float) / x_scale
    ys = np.asarray(g[y].values, dtype=float)
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.pcolormesh(_edges(xs), _edges(ys), codes, cmap=cmap, vmin=-0.5, vmax=len(present) - 0.5, shading="flat")
    ax.set_xlabel(x_label or x)
    ax.set_ylabel(y_label or y)
    if title:
        ax.set_title(title)
    handles = [Patch(facecolor=palette[c], edgecolor="0.3", label=c) for c in present]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
              title={"final_kind": "final shape"}.get(var, "sequence"))
    return ax


def _edges(c):
    c = np.asarray(c, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


# ----------------------------------------------------------------------------
# command line: jaxves sweep
# ----------------------------------------------------------------------------
def _parser():
    p = argparse.ArgumentParser(
        prog="jaxves sweep",
        description="Batched sweep over field strength beta and pulse width: transition sequence and final "
                    "shape per member, saved to a NetCDF file after every chunk (resumable).",
        epilog="Times in units of t_c; widths are absolute unless --width-in-tm. Example: jaxves sweep --pulse up "
               "--beta-range 0.5 4 --width-range 0 3 --width-in-tm --nbeta 24 --nwidth 24 --out phase_up.nc")
    p.add_argument("--pulse", choices=("up", "bp", "dc"), default="up",
                   help="UP(width), BP(width, width), or DC (no width axis)")
    p.add_argument("--beta-range", nargs=2, type=float, default=(0.5, 4.0), metavar=("LO", "HI"))
    p.add_argument("--width-range", nargs=2, type=float, default=(0.0, 31.5), metavar=("LO", "HI"))
    p.add_argument("--width-in-tm", action="store_true", help="--width-range is in units of t_m")
    p.add_argument("--nbeta", type=int, default=24)
    p.add_argument("--nwidth", type=int, default=24)
    p.add_argument("--n", type=int, default=16, help="intervals of the generating curve")
    p.add_argument("--dt", type=float, default=0.1, help="time step")
    p.add_argument("--scheme", choices=("sbdf1", "sbdf2"), default="sbdf2")
    p.add_argument("--t-end", type=float, default=44.0, dest="t_end")
    p.add_argument("--nu", type=float, default=0.9)
    p.add_argument("--chi", type=float, default=0.01)
    p.add_argument("--sigma-r", type=float, default=0.1, dest="sigma_r")
    p.add_argument("--lam", type=float, default=1.0)
    p.add_argument("--branch", choices=("prolate", "oblate"), default="prolate", help="stress-free initial shape")
    p.add_argument("--chunk-size", type=int, default=None, dest="chunk_size")
    p.add_argument("--batching", choices=BATCHINGS, default="auto")
    p.add_argument("--switch-start", type=float, default=Numerics.switch_start, dest="switch_start",
                   help="first step after every switch of the field, as a fraction of dt (graded up to dt; 0: none)")
    p.add_argument("--switch-window", type=float, default=Numerics.switch_window, dest="switch_window",
                   help="time over which the graded steps after a switch grow to dt (0: equal steps)")
    p.add_argument("--no-resume", action="store_true", help="start again even if --out exists")
    p.add_argument("--plot", metavar="FILE.png", help="also draw the map of the sequence and final shape")
    p.add_argument("--out", required=True, metavar="FILE.nc")
    p.add_argument("--quiet", action="store_true")
    return p


def cli_main(argv=None) -> int:
    """``jaxves sweep ...``: returns the exit code (0 ok, 1 some members failed, 2 usage error)."""
    from . import runtime

    runtime.configure()
    parser = _parser()
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as e:
        return int(e.code or 0)
    from . import pulses

    try:
        physics = Physics(nu=args.nu, chi=args.chi, beta=1.0, sigma_r=args.sigma_r, lam=args.lam)
        numerics = Numerics(n=args.n, dt=args.dt, scheme=args.scheme, switch_start=args.switch_start,
                            switch_window=args.switch_window)
        if args.nbeta < 1 or args.nwidth < 1:
            raise ValueError("--nbeta and --nwidth must be >= 1")
        grid = {"beta": np.linspace(*args.beta_range, args.nbeta)}
        t_m = float(physics.t_m)
        if args.pulse == "dc":
            make_pulse = lambda: pulses.dc()  # noqa: E731
        else:
            lo, hi = args.width_range
            scale = t_m if args.width_in_tm else 1.0
            grid["width"] = np.linspace(lo * scale, hi * scale, args.nwidth)
            make_pulse = pulses.unipolar if args.pulse == "up" else (lambda width: pulses.bipolar(width, width))
        ds = run_sweep(physics, make_pulse, grid, args.t_end, numerics, args.out, chunk_size=args.chunk_size,
                       resume=not args.no_resume, batching=args.batching, progress=not args.quiet,
                       attrs={"pulse_type": args.pulse})
    except (ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted; rerun the same command to resume {args.out}", file=sys.stderr)
        return 130
    seqs, counts = np.unique(np.asarray(ds["sequence"].values, dtype=str), return_counts=True)
    failed = int(np.sum(ds["status"].values != 0))
    print(f"wrote {args.out}: {ds.sizes['member']} members, {failed} failed; sequences "
          + ", ".join(f"{s}: {c}" for s, c in zip(seqs, counts)))
    if args.plot and args.pulse != "dc":
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), constrained_layout=True)
        label = "UP(w)" if args.pulse == "up" else "BP(w, w)"
        for ax, var in zip(axes, ("sequence", "final_kind")):
            phase_map_figure(ds, var, x="width", y="beta", x_scale=t_m, x_label="pulse width w / t_m",
                             y_label="field strength beta", title=f"{label}: {var.replace('_', ' ')}", ax=ax)
        fig.savefig(args.plot, dpi=150)
        print(f"wrote {args.plot}")
    return 1 if failed else 0
