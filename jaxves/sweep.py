"""Batched parameter sweeps: many simulations through one compiled program, saved as they finish.

A sweep runs a set of *members* that differ in any Physics field (beta, chi,
sigma_r, nu, ...) and/or any parameter of the pulse (widths, ratios, ...),
all with the same Numerics (n, dt, scheme), through one jitted
``jaxves.solve`` mapped over the members, in chunks, and records a
per-member summary in one labelled NetCDF file that is rewritten (atomically)
after every chunk. An interrupted sweep resumes where it stopped.

    import jax; jax.config.update("jax_enable_x64", True)
    import numpy as np, jaxves, jaxves.io
    from jaxves import pulses, sweep
    ds = sweep.run_sweep(
        jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=0.1),
        lambda width: pulses.unipolar(width),          # pulse parameters by keyword
        {"beta": np.linspace(0.5, 4, 24), "width": np.linspace(0, 31.5, 24)},
        t_end=44.0, numerics=jaxves.Numerics(n=24, dt=0.05), out_path="phase_up.nc")
    grid = jaxves.io.as_grid(ds)                       # dims (beta, width)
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
equal length and are zipped (a list of points). The initial shape is
``shapes.initial_shape`` (stress-free, on ``branch``) at each member's nu, as in a
single run (or a given Shape).

Time steps (why not one ``n_steps`` for all)
--------------------------------------------
``jaxves.solve`` runs a static number of steps per pulse segment, each
segment with dt = length / steps. Sharing one tuple across pulse widths (taken
from the longest width) would leave the long segments of short pulses with
far larger steps than dt (UP(0) at t_end = 44 and a grid up to 31.5: 125 steps
for the whole run) or, with the per-segment maxima, cost 70 % more steps. A
sweep instead gives every member exactly the steps that a single run would
take, ``pulse.steps(t_end, numerics.dt, numerics.ramp())`` (graded steps
after each switch, then equal steps of at most dt), laid out as per-member arrays of step sizes and levels
(:class:`StepPlan`, an array pytree that stands in for the pulse inside
``solve``) and padded at the end with dt = 0 steps, which the integrator
treats as no-ops. All members then share one static step count (the largest
member total, at most ceil(t_end / dt) + number of segments), hence one
compiled program for the whole sweep, and each member's result equals its own
unbatched ``solve`` run to round-off (tests/test_sweep.py). Padding steps are
skipped through ``lax.cond`` under ``lax.map`` (the CPU default) and cost a
full step each under ``vmap`` (both branches run), so members of a vmapped
sweep should need similar step counts.

Every segment starts with graded steps (``Numerics.switch_start``,
``switch_window``), exactly as in a single run.

With error-controlled steps (``Numerics(rtol > 0)``, ``jaxves.adaptive``) every
member takes its own steps instead, as its single run would: the members' pulses
travel as one Pulse of per-member switch times and levels (padded with switches
after t_end that keep the last level), each member's steps land on its own
switches, and its per-step outputs fill up to numerics.max_steps rows. Under
``lax.map`` (the CPU default) a member costs its own steps; under ``vmap`` the
batch runs until its slowest member ends. The file's ``steps`` and ``dt_max``
are then the steps taken and the largest one (benchmarks/adaptive_sweep.py
measures throughput and error against the fixed steps).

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
chunk is padded with copies of its last member (discarded). On a CPU,
``jaxves.runtime.use_host_devices(K)`` before the first JAX computation (what
``jaxves sweep --devices K`` and sweeps/phase_diagram.py do, one device per
core by default) splits it into K devices, so that K cores run members.

Several hosts: start every process with ``jax.distributed.initialize(...)``
(coordinator address, number of processes, process id; automatic on Slurm /
Cloud TPU) before anything else, then call ``run_sweep`` with the same
arguments on every process. ``jax.devices()`` then lists the devices of all
hosts, the mesh spans them, every process builds the same chunk inputs and
contributes its addressable shards (``jax.make_array_from_callback``), the
results are gathered to every process
(``jax.experimental.multihost_utils.process_allgather``) and only process 0
writes the file (and draws the progress bar). The output path must be on a
file system that all processes see (for resuming, every process reads it);
before the first chunk the processes compare what they are about to compute
and all raise ValueError if they differ. To resume, stop every process of the
job and start the job again. Launching on Slurm, on the GPUs of one host, or
as processes of one machine: docs/multihost.md (tested by
tests/test_multihost.py).

File
----
One self-describing NetCDF file rather than per-chunk files (format
``jaxves-sweep-1``, described in ``jaxves.io``; read it with
``jaxves.io.load_sweep`` and ``jaxves.io.as_grid``, draw it with
``jaxves.plot.phase_map_figure``), rewritten atomically after every chunk, so
that a reader always sees a complete file. Global attributes record a ``fingerprint`` (hash of
everything that determines the results) and ``engine_hash`` (hash of the
solver's source, :func:`engine_hash`; resuming with a changed solver warns and
appends the new hash). With ``resume=True`` an existing file with the same
fingerprint is continued: members with ``done == 1`` are not recomputed; a
different fingerprint raises ValueError (use another path or resume=False).

A member that goes unstable (integrate's status: NaN, drift, axis crossing)
freezes at its last good state inside the compiled loop and is flagged by its
status; the other members are unaffected. Every member also records its
``peak_resolution`` (the largest curvature x node spacing over its steps): above
``integrate.SHARPENED_LIMIT`` it completed through an under-resolved shape.
``refine_stops`` reruns the members that stopped or sharpened at finer settings
in turn, until each completes unsharpened or stops at the same time at two
successive settings (a converged stop: an event of the model, which
``with_refinements`` draws as its own category); sweeps/phase_diagram.py refines
its maps so (the BP map: of its 17 stops and 108 sharpened members 84 complete,
41 are converged stops of the pole collapse, sweeps/results/phase_summary.md).
"""
from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import math
import os
import time as _time
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils

from . import __version__, compilation, integrate, pulses, solver
from ._checks import require_x64
from .config import PHYSICS_FIELDS, Numerics, Physics
from .diagnostics import transition_sequence
from .geometry import Shape, area, aspect_ratio, pole_to_pole_ratio, volume, with_resolution
from .shapes import initial_shape
from .solver import SaveAt, plan_steps, solve, step_ramp
from .io import SWEEP_FORMAT, SWEEP_SCALARS, SWEEP_STRINGS, load_sweep, sweep_dataset, write_atomic
from .progress import MEMBERS, ProgressBar

__all__ = [
    "StepPlan",
    "expand_grid",
    "member_schedule",
    "auto_chunk_size",
    "engine_hash",
    "run_sweep",
    "run_points",
    "refine_stops",
    "needs_refinement",
    "with_refinements",
]

BATCHINGS = ("auto", "map", "vmap")

# The phase maps over field strength and pulse width (``jaxves sweep``, sweeps/phase_diagram.py): the seed's
# ranges, and the resolution at which all 12 test BP pulses of benchmarks/results/reversal_steps.md complete.
MAP_BETA = (0.5, 4.0)
MAP_WIDTH_TM = (0.0, 3.0)  # pulse widths, in units of t_m
MAP_POINTS = 24  # per axis
MAP_T_END = 44.0
MAP_N, MAP_DT = 24, 0.05


def _symmetric_bipolar(width):
    return pulses.bipolar(width, width)


#: pulse families of the phase maps: name -> (label, make_pulse(width))
PULSE_FAMILIES = {"up": ("UP(w)", pulses.unipolar), "bp": ("BP(w, w)", _symmetric_bipolar)}


# ----------------------------------------------------------------------------
# members and their step schedules
# ----------------------------------------------------------------------------
class StepPlan(eqx.Module):
    """Per-step sizes and levels of one member (arrays (steps,)), in the place of a Pulse.

    ``jaxves.solve`` asks its pulse for ``step_times(t_end, n_steps)``;
    a StepPlan answers with its own arrays (padding steps have dt = 0), so the
    same compiled program runs members with different segment lengths.
    """

    dts: jax.Array
    levels: jax.Array
    restart_flags: jax.Array  # True on the first step of each pulse segment (Pulse.restarts)
    n_segments = 1
    time_scale = math.inf  # the steps are planned already

    def step_times(self, t_end, n_steps, ramp=()):
        t0 = jnp.concatenate([jnp.zeros(self.dts.shape[:-1] + (1,), self.dts.dtype),
                              jnp.cumsum(self.dts, axis=-1)[..., :-1]], axis=-1)
        return t0, self.dts, self.levels

    def restarts(self, n_steps):
        return self.restart_flags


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
    """(dts, levels, restarts, real_steps) of one member, padded with dt = 0 steps to ``length``.

    The steps are those of ``jaxves.solve(..., n_steps=pulse.steps(t_end, dt,
    ramp), ...)`` with dt and the graded steps after each switch (ramp) from
    ``numerics`` (see ``Numerics.ramp`` and ``jaxves.pulses``).
    """
    n_steps = plan_steps(pulse, t_end, numerics)
    ramp = step_ramp(pulse, numerics)
    _, dts, lv = (np.asarray(x, dtype=np.float64) for x in pulse.step_times(t_end, n_steps, ramp))
    total = int(dts.size)
    length = total if length is None else int(length)
    if total > length:
        raise ValueError(f"member needs {total} steps, more than the padded length {length}")
    pad = length - total
    return (np.concatenate([dts, np.zeros(pad)]), np.concatenate([lv, np.zeros(pad)]),
            np.concatenate([pulse.restarts(n_steps), np.zeros(pad, bool)]), total)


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


def _member_run(inputs, numerics, unit, t_end):
    """One member through ``jaxves.solve`` -> summary arrays. inputs = (r0, z0, physics, dts, levels,
    restarts) with fixed steps, (r0, z0, physics, pulse) with error-controlled steps (to t_end).

    unit (static): every member has lam == 1, checked on the host; lam is then made a
    concrete 1 so that the step skips the double layer (solve takes the general path
    for a traced lam)."""
    r0, z0, physics, *drive = inputs
    if unit:
        physics = eqx.tree_at(lambda p: p.lam, physics, 1.0)
    if numerics.adaptive:
        sol = solve(Shape(r0, z0), physics, drive[0], t_end, numerics, SaveAt(steps=True))
    else:
        dts, levels, restarts = drive
        steps = dts.shape[-1]
        sol = solve(Shape(r0, z0), physics, StepPlan(dts, levels, restarts), jnp.sum(dts), numerics,
                    SaveAt(steps=True), n_steps=(steps,), checkpoint_every=steps)
    state = sol.state
    out = {k: sol.steps[k] for k in ("t", "aspect_ratio", "pole_ratio", "area", "volume")}
    out.update(status=state.status, fail_time=state.fail_time, t_reached=state.t, r=state.r, z=state.z,
               peak_resolution=state.peak_resolution, peak_time=state.peak_time)
    return out


def _batched_fn(numerics: Numerics, unit: bool, t_end: float, batching: str, devices: tuple):
    """jit(shard_map(map or vmap of one member)) over a 1-D mesh of ``devices`` (cached)."""
    key = (tuple(getattr(numerics, f.name) for f in dataclasses.fields(numerics)), unit, t_end, batching,
           tuple(d.id for d in devices))
    if key in _COMPILED:
        return _COMPILED[key]
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    def member(inputs):
        return _member_run(inputs, numerics, unit, t_end)

    def local(inputs):
        if batching == "vmap":
            return jax.vmap(member)(inputs)
        return jax.lax.map(member, inputs)

    mesh = Mesh(np.asarray(devices), ("batch",))
    spec = PartitionSpec("batch")
    if len(devices) > 1:
        local = jax.shard_map(local, mesh=mesh, in_specs=(spec,), out_specs=spec, check_vma=False)
    fn = jax.jit(local, compiler_options=compilation.options(compilation.compile_of(numerics)))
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
        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree.map(np.asarray, tree)


# ----------------------------------------------------------------------------
# post-processing of one chunk (numpy)
# ----------------------------------------------------------------------------
def _summarise(raw: dict, i: int, init: dict, series_t: np.ndarray, adaptive: bool) -> dict:
    """Per-member summary from the raw batch output (member i); with error-controlled steps (adaptive)
    also the steps taken and the largest (fixed steps: planned, in the store from the start)."""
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
    taken = dict(steps=t.size - 1, dt_max=float(np.max(np.diff(t), initial=0.0))) if adaptive else {}
    return dict(**taken,
        status=status, fail_time=float(raw["fail_time"][i]), t_reached=t_reached,
        peak_resolution=float(raw["peak_resolution"][i]), peak_time=float(raw["peak_time"][i]),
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


# ----------------------------------------------------------------------------
# the file's fingerprints
# ----------------------------------------------------------------------------
ENGINE_MODULES = ("config", "geometry", "spectral", "elliptic", "kernels", "quadrature", "electric", "stokes",
                  "membrane", "integrate", "solver", "outputs", "shapes", "pulses", "diagnostics")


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
        progress: a progress bar of the members on stderr (``jaxves.progress``), updated after
            every chunk. attrs: extra global attributes.
    Returns:
        xarray.Dataset of the file (all members if it finished, else those done).
    Raises:
        ValueError for bad input or a file from a different sweep; TypeError without float64.
    """
    require_x64()
    t_end, batching, devices = _checked_settings(base_physics, numerics, t_end, batching, devices)
    plan = _plan_members(base_physics, make_pulse, grid, product, t_end, numerics, shape, branch, series_dt)
    fingerprint = _fingerprint(_fingerprint_payload(plan))
    engine = engine_hash()
    store = _new_store(plan)
    resumed = resume and os.path.exists(out_path)
    kept = {}
    if resumed:
        engine, kept = _continue_file(store, out_path, fingerprint, engine)
    chunk_size = _rounded_chunk_size(chunk_size, plan, len(devices), batching)
    file_attrs = {**_run_attrs(plan, fingerprint, engine, chunk_size, batching, devices),
                  **_parameter_attrs(plan, base_physics, grid), **(attrs or {}), **kept}
    results = _SweepFile(out_path, plan, store, file_attrs)
    if not resumed:
        results.save()
    _run_chunks(results, batching, devices, chunk_size, max_chunks, on_chunk, progress)
    return results.final_dataset()


def _level_name(n, dt, rtol) -> str:
    return f"n={int(n)}, " + (f"rtol={float(rtol):g}" if rtol else f"dt={float(dt):g}")


def run_points(base_physics: Physics, make_pulse, points: dict, t_end: float, numerics: Numerics, path: str,
               **sweep_options):
    """``run_sweep`` of the zipped ``points`` (product=False) into ``path``: continued where the file holds the
    same sweep, started again where it holds other points."""
    try:
        return run_sweep(base_physics, make_pulse, points, t_end, numerics, path, product=False, **sweep_options)
    except ValueError as err:
        if "different sweep" not in str(err):
            raise
        return run_sweep(base_physics, make_pulse, points, t_end, numerics, path, product=False, resume=False,
                         **sweep_options)


def refine_stops(ds, base_physics: Physics, make_pulse, t_end: float, levels, path_of, *, tolerance: float = 0.05,
                 **sweep_options) -> dict:
    """Rerun the members of the sweep ``ds`` that stopped (status != 0) or completed through a shape sharpened to
    about one node spacing (``peak_resolution`` above ``integrate.SHARPENED_LIMIT``) at each finer Numerics of
    ``levels`` in turn, until each completes unsharpened or stops at the same time (within ``tolerance``) at two
    successive levels.

    A stop that stays put as the resolution is refined is an event of the model that no resolution passes
    (the pole collapse: README, Known limitations); one that moves or goes away was the sweep's resolution
    limit. Each level is a sweep of the members still pending (``run_sweep`` over their grid points,
    product=False, into ``path_of(level_index, numerics)``; a file of other points there is started again);
    ``sweep_options`` go to every ``run_sweep`` (branch, shape, devices, progress, ...). Returns {member:
    dict(outcome 'completed' / 'converged stop' / 'unresolved', stops [(level name, status or 'sharpened',
    time of the stop or of the peak)], and where not unresolved the sequence and final shape of the last run
    and its level)}.
    """
    pending = [int(i) for i in np.nonzero(needs_refinement(ds))[0]]
    base = _level_name(ds.attrs["numerics_n"], ds.attrs["numerics_dt"], ds.attrs.get("numerics_rtol", 0.0))
    out = {i: dict(stops=[_outcome_of(ds, i, base)]) for i in pending}
    names = json.loads(ds.attrs["grid_names"])
    for k, numerics in enumerate(levels):
        if not pending:
            break
        points = {name: ds[name].values[pending] for name in names}
        other = run_points(base_physics, make_pulse, points, t_end, numerics, path_of(k, numerics), **sweep_options)
        name, still, refine = _level_name(numerics.n, numerics.dt, numerics.rtol), [], needs_refinement(other)
        for j, i in enumerate(pending):
            reached = dict(sequence=str(other["sequence"][j].values), final_kind=str(other["final_kind"][j].values),
                           level=name)
            if not refine[j]:
                out[i].update(outcome="completed", **reached)
                continue
            previous = out[i]["stops"][-1]
            out[i]["stops"].append(_outcome_of(other, j, name))
            status, stop = out[i]["stops"][-1][1:]
            stopped_twice = status != SHARPENED and previous[1] != SHARPENED
            if k > 0 and stopped_twice and abs(stop - previous[2]) <= tolerance:  # two refinements, not the sweep's own
                out[i].update(outcome="converged stop", **reached)
            else:
                still.append(i)
        pending = still
    for i in pending:
        out[i]["outcome"] = "unresolved"
    return out


#: the outcome of a member that completed through a shape sharpened to about one node spacing (refine_stops)
SHARPENED = "sharpened"


def needs_refinement(ds) -> np.ndarray:
    """Members that stopped or completed sharpened (a file without peak_resolution: the stopped ones)."""
    stopped = ds["status"].values != 0
    if "peak_resolution" not in ds:
        return stopped
    return stopped | integrate.sharpened(ds["peak_resolution"].values)


def _outcome_of(ds, i: int, level: str) -> tuple:
    """(level, status, stop time) of a stopped member, (level, SHARPENED, time of the peak) of a sharpened one."""
    status = int(ds["status"][i])
    if status != 0:
        return level, status, float(ds["fail_time"][i])
    return level, SHARPENED, float(ds["peak_time"][i])


def with_refinements(ds, refined: dict):
    """A copy of the sweep ``ds`` with each refined member (``refine_stops``) replaced: a completed one by its
    finer run's sequence and final shape, a converged stop by the category 'converged stop' (status 0, so
    that maps draw it as its own category); unresolved members stay failed."""
    ds = ds.copy(deep=True)
    for i, r in refined.items():
        if r["outcome"] == "unresolved":
            continue
        completed = r["outcome"] == "completed"
        ds["status"][i] = 0
        ds["sequence"][i] = r["sequence"] if completed else "converged stop"
        ds["final_kind"][i] = r["final_kind"] if completed else "converged stop"
    return ds


def _checked_settings(base_physics, numerics, t_end, batching, devices):
    """(t_end as a float, batching with 'auto' resolved, devices as a tuple); TypeError or ValueError if bad."""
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
    return t_end, batching, devices


# ----------------------------------------------------------------------------
# the members: physics, pulses, step schedules, initial shapes
# ----------------------------------------------------------------------------
@dataclasses.dataclass
class _SweepPlan:
    """What a sweep computes: per-member inputs (leading axis: member) and the settings they share."""

    params: dict  # grid name -> values (members,)
    grid_shape: tuple | None  # shape of the product grid, None for zipped points
    product: bool
    phys_names: list  # grid names that are Physics fields
    pulse_names: list  # grid names passed to make_pulse
    physics_values: dict  # every Physics field -> values (members,)
    physics: Physics  # the same, as a Physics of array leaves
    unit: bool  # every member has lam == 1
    pulses: list
    drives: pulses.Pulse | None  # error-controlled steps: the pulses as one Pulse of (members, ...) leaves
    dts: np.ndarray  # step sizes (members, steps), padded with dt = 0 (steps = 0 with error-controlled steps)
    levels: np.ndarray  # field levels of those steps
    restarts: np.ndarray  # True on the first step of each pulse segment
    steps: list  # real (unpadded) steps per member
    r0: np.ndarray  # initial shapes (members, n + 1)
    z0: np.ndarray
    init: dict  # initial aspect_ratio, pole_ratio, area, volume (members,)
    start: str  # the branch, or 'given shape'
    numerics: Numerics  # with the symmetry and the compile resolved (by all members' padded steps)
    t_end: float
    series_t: np.ndarray  # times of the saved series

    @property
    def length(self) -> int:
        """Steps of every member's padded schedule (the compiled step count; numerics.max_steps, the
        attempted steps' budget, with error-controlled steps)."""
        return self.numerics.max_steps if self.numerics.adaptive else self.dts.shape[1]


def _plan_members(base_physics, make_pulse, grid, product, t_end, numerics, shape, branch, series_dt):
    """The _SweepPlan of ``grid`` (members expanded as ``expand_grid``)."""
    params, grid_shape = expand_grid(grid, product)
    phys_names = [k for k in params if k in PHYSICS_FIELDS]
    pulse_names = [k for k in params if k not in PHYSICS_FIELDS]
    values, physics = _member_physics(base_physics, params, phys_names)
    m = len(values["nu"])
    pulse_list = [make_pulse(**{k: float(params[k][i]) for k in pulse_names}) for i in range(m)]
    if numerics.adaptive:
        drives, (dts, levels, restarts), steps = _stacked_pulses(pulse_list, t_end), np.zeros((3, m, 0)), [0] * m
    else:
        drives = None
        dts, levels, restarts, steps = _stacked_schedules(pulse_list, t_end, numerics)
    r0, z0, init = _initial_shapes(shape, branch, values["nu"], numerics.n)
    return _SweepPlan(
        params=params, grid_shape=grid_shape, product=product, phys_names=phys_names, pulse_names=pulse_names,
        physics_values=values, physics=physics, unit=bool(np.all(values["lam"] == 1.0)), pulses=pulse_list,
        drives=drives, dts=dts, levels=levels, restarts=restarts, steps=steps, r0=r0, z0=z0, init=init,
        start=branch if shape is None else "given shape",
        numerics=compilation.chosen(_resolved_numerics(r0, z0, numerics), None if numerics.adaptive else dts.size),
        t_end=t_end, series_t=_series_times(t_end, series_dt))


def _member_physics(base_physics, params, phys_names):
    """({Physics field: values (members,)}, the same as a Physics): base_physics with the swept fields set.

    The Physics constructor validates the concrete arrays."""
    m = len(next(iter(params.values())))
    values = {f: np.broadcast_to(np.asarray(getattr(base_physics, f), dtype=np.float64), (m,)).copy()
              for f in PHYSICS_FIELDS}
    for k in phys_names:
        values[k] = params[k]
    return values, Physics(**{k: jnp.asarray(v) for k, v in values.items()})


def _stacked_schedules(pulse_list, t_end, numerics):
    """(dts, levels, restarts) arrays (members, longest schedule) of ``member_schedule``, padded with
    dt = 0, and the real step count of each member."""
    schedules = [member_schedule(p, t_end, numerics) for p in pulse_list]
    steps = [s[3] for s in schedules]
    length = max(steps)
    dts, levels, restarts = (np.stack(arrays) for arrays in zip(*[member_schedule(p, t_end, numerics, length)[:3]
                                                                   for p in pulse_list]))
    return dts, levels, restarts, steps


def _stacked_pulses(pulse_list, t_end):
    """The members' pulses as one Pulse of (members, k) switch times and (members, k + 1) levels, for
    error-controlled steps: each ``Pulse.padded`` to k switches (the most of any member, at least
    ``solver.ADAPTIVE_SWITCHES``, as its own run pads it). ValueError unless every member's pulse is a
    piecewise-constant jaxves.pulses.Pulse with one rise time (a static part of the program)."""
    if not all(isinstance(p, pulses.Pulse) for p in pulse_list):
        raise ValueError("sweeps with error-controlled steps (numerics.rtol > 0) take piecewise-constant pulses "
                         "(jaxves.pulses.Pulse); run waveforms with fixed steps (rtol = 0)")
    rises = sorted({p.rise_time for p in pulse_list})
    if len(rises) > 1:
        raise ValueError(f"sweeps with error-controlled steps need one rise_time for every member, got {rises}")
    count = max([p.n_switches for p in pulse_list] + [solver.ADAPTIVE_SWITCHES])
    padded = [p.padded(count, t_end) for p in pulse_list]
    return jax.tree.map(lambda *leaves: np.stack([np.asarray(x) for x in leaves]), *padded)


def _initial_shapes(shape, branch, nus, n):
    """(r0, z0) arrays (members, n+1) and the initial diagnostics per member."""
    m = len(nus)
    if shape is not None:
        if not isinstance(shape, Shape):
            raise TypeError("shape must be a jaxves.Shape or None")
        shapes = {None: with_resolution(shape, n)}
        keys = [None] * m
    else:
        keys = [float(nu) for nu in nus]
        shapes = {nu: initial_shape(nu, n, branch=branch) for nu in sorted(set(keys))}
    diag = {k: dict(aspect_ratio=float(aspect_ratio(s)), pole_ratio=float(pole_to_pole_ratio(s)),
                    area=float(area(s)), volume=float(volume(s))) for k, s in shapes.items()}
    r0 = np.stack([np.asarray(shapes[k].r) for k in keys])
    z0 = np.stack([np.asarray(shapes[k].z) for k in keys])
    init = {q: np.asarray([diag[k][q] for k in keys]) for q in ("aspect_ratio", "pole_ratio", "area", "volume")}
    return r0, z0, init


def _resolved_numerics(r0, z0, numerics):
    """``numerics`` with its symmetry resolved over the distinct initial shapes (``integrate.resolve_symmetry``)."""
    nodes = numerics.n + 1
    distinct = np.unique(np.concatenate([r0, z0], axis=1), axis=0)
    return integrate.resolve_symmetry([Shape(row[:nodes], row[nodes:]) for row in distinct], numerics)


def _series_times(t_end, series_dt):
    """Times of the saved aspect-ratio series: 0 to t_end in steps of series_dt (default t_end / 176)."""
    series_dt = t_end / 176.0 if series_dt is None else float(series_dt)
    return np.linspace(0.0, t_end, int(round(t_end / series_dt)) + 1)


def _rounded_chunk_size(chunk_size, plan, n_devices, batching):
    """Members per compiled call (default ``auto_chunk_size``), rounded up to a multiple of the device count."""
    if chunk_size is None:
        chunk_size = auto_chunk_size(plan.numerics.n, plan.length, n_devices, batching)
    chunk_size = int(chunk_size)
    if chunk_size < 1:
        raise ValueError(f"chunk_size = {chunk_size} must be >= 1")
    return -(-chunk_size // n_devices) * n_devices


# ----------------------------------------------------------------------------
# the file: fingerprint, attributes, resuming, saving
# ----------------------------------------------------------------------------
def _numerics_attrs(numerics: Numerics) -> dict:
    return {f.name: getattr(numerics, f.name) for f in dataclasses.fields(numerics)}


def _fingerprint_payload(plan: _SweepPlan) -> dict:
    """Everything that determines the results, as hashed into the file's ``fingerprint``."""
    return dict(format=SWEEP_FORMAT, params={k: v.tolist() for k, v in plan.params.items()}, product=plan.product,
                physics={k: v.tolist() for k, v in plan.physics_values.items()},
                numerics=_numerics_attrs(plan.numerics), t_end=plan.t_end, pulses=[p.describe() for p in plan.pulses],
                schedule=hashlib.sha256(plan.dts.tobytes() + plan.levels.tobytes()).hexdigest(),
                shapes=hashlib.sha256(plan.r0.tobytes() + plan.z0.tobytes()).hexdigest(),
                series=plan.series_t.tolist())


def _utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _run_attrs(plan: _SweepPlan, fingerprint: str, engine: str, chunk_size: int, batching: str, devices) -> dict:
    """Global attributes that identify the sweep and describe its layout and run (devices, batching, version)."""
    return {
        "format": SWEEP_FORMAT, "title": "jaxves parameter sweep", "fingerprint": fingerprint,
        "engine_hash": engine, "created": _utc_now(),
        "grid_names": json.dumps(list(plan.params)),
        "grid_shape": json.dumps(list(plan.grid_shape) if plan.grid_shape else []),
        "product": int(plan.product), "t_end": plan.t_end, "steps_per_member": int(plan.length),
        "chunk_size": int(chunk_size), "batching": batching, "n_devices": len(devices),
        "platform": devices[0].platform, "branch": plan.start,
        "status_messages": json.dumps({str(k): v for k, v in integrate.STATUS_MESSAGES.items()}),
        "pulse_parameters": json.dumps(plan.pulse_names), "physics_parameters": json.dumps(plan.phys_names),
        "jaxves_version": __version__,
    }


def _parameter_attrs(plan: _SweepPlan, base_physics: Physics, grid: dict) -> dict:
    """physics_<field> (the base value or 'swept'), numerics_<field>, grid_<name> (axis values or points)."""
    out = {f"physics_{k}": float(getattr(base_physics, k)) if k not in plan.phys_names else "swept"
           for k in plan.physics_values}
    out.update({f"numerics_{k}": int(v) if isinstance(v, bool) else v
                for k, v in _numerics_attrs(plan.numerics).items()})
    out.update({f"grid_{k}": np.asarray(grid[k], dtype=np.float64).reshape(-1) if plan.product else v
                for k, v in plan.params.items()})
    return out


def _new_store(plan: _SweepPlan) -> dict:
    """The per-member arrays of a file with no member computed yet (pulse, steps and dt_max filled in)."""
    m, n_series, n_nodes = len(plan.steps), len(plan.series_t), plan.numerics.n + 1
    store = {name: np.full(m, fill, dtype=dtype) for name, (dtype, fill, _, _) in SWEEP_SCALARS.items()}
    for name in SWEEP_STRINGS:
        store[name] = np.asarray([""] * m, dtype=object)
    for name, width in (("aspect_ratio_series", n_series), ("pole_ratio_series", n_series),
                        ("final_r", n_nodes), ("final_z", n_nodes)):
        store[name] = np.full((m, width), np.nan)
    store["pulse"] = np.asarray([p.describe() for p in plan.pulses], dtype=object)
    store["steps"] = np.asarray(plan.steps, dtype=np.int32)
    store["dt_max"] = plan.dts.max(axis=1, initial=np.nan if plan.numerics.adaptive else 0.0)
    return store


def _continue_file(store: dict, out_path: str, fingerprint: str, engine: str) -> tuple:
    """Load an existing file of the same sweep into ``store``; returns its engine_hash with ``engine`` appended
    and the attributes that a resumed file keeps (when it was created and last updated).

    ValueError if the file holds a different sweep; a warning if members are left to a changed solver.
    """
    old = load_sweep(out_path)
    if old.attrs.get("fingerprint") != fingerprint:
        raise ValueError(f"{out_path} holds a different sweep (fingerprint {old.attrs.get('fingerprint')} "
                         f"!= {fingerprint}); use another out_path or resume=False")
    engines = str(old.attrs.get("engine_hash", ""))
    if engine not in engines.split(","):
        if np.any(old["done"].values == 0):
            warnings.warn(f"resuming {out_path} with a changed solver (engine_hash {engine} not in {engines}): "
                          "the members computed before and after the change may differ slightly", stacklevel=3)
        engine = engines + "," + engine if engines else engine
    for name in list(SWEEP_SCALARS) + ["aspect_ratio_series", "pole_ratio_series", "final_r", "final_z"]:
        if name in old:  # a file written before a field was added keeps its fill value
            store[name] = old[name].values.copy()
    for name in SWEEP_STRINGS:  # empty strings may come back as NaN or None
        store[name] = np.asarray(["" if (isinstance(s, float) or s is None) else str(s) for s in old[name].values],
                                 dtype=object)
    return engine, {k: old.attrs[k] for k in ("created", "updated") if k in old.attrs}


@dataclasses.dataclass
class _SweepFile:
    """The per-member results (``store``) and the file they are saved to (by process 0)."""

    path: str
    plan: _SweepPlan
    store: dict
    attrs: dict

    def _dataset(self, attrs):
        return sweep_dataset(self.store, self.plan.params, self.plan.series_t, self.plan.numerics.n + 1, attrs)

    def _complete(self) -> int:
        return int(np.all(self.store["done"] == 1))

    def record(self, raw: dict, members: np.ndarray, chunk_id: int):
        """Store the summaries of one chunk (``raw``: its batch output, row j for member members[j])."""
        for j, i in enumerate(members):
            summary = _summarise(raw, j, {k: v[i] for k, v in self.plan.init.items()}, self.plan.series_t,
                                 self.plan.numerics.adaptive)
            for k, v in summary.items():
                self.store[k][i] = v
            self.store["done"][i] = 1
            self.store["chunk"][i] = chunk_id

    def save(self):
        """Rewrite the file atomically (process 0 only), stamped with the time and whether it is complete."""
        if jax.process_index() == 0:
            self.attrs["updated"] = _utc_now()
            self.attrs["complete"] = self._complete()
            write_atomic(self._dataset(self.attrs), self.path)

    def final_dataset(self):
        """The Dataset of the results as they stand (what ``run_sweep`` returns)."""
        return self._dataset(dict(self.attrs, complete=self._complete()))


# ----------------------------------------------------------------------------
# the chunk loop
# ----------------------------------------------------------------------------
def _run_chunks(results: _SweepFile, batching, devices, chunk_size, max_chunks, on_chunk, progress):
    """Compute the members not yet done, chunk_size at a time (at most max_chunks chunks), saving after each."""
    plan, store = results.plan, results.store
    fn, sharding = _batched_fn(plan.numerics, plan.unit, plan.t_end, batching, devices)
    todo = np.nonzero(store["done"] == 0)[0]
    chunk_base = int(store["chunk"].max()) + 1
    planned = todo if max_chunks is None else todo[:max_chunks * chunk_size]
    _check_same_chunks(results.attrs["fingerprint"], batching, devices, chunk_size, planned, chunk_base)
    bar = ProgressBar(len(store["done"]), label=MEMBERS) if progress and jax.process_index() == 0 else None
    try:
        for computed, start in enumerate(range(0, len(todo), chunk_size)):
            if max_chunks is not None and computed >= max_chunks:
                break
            members = todo[start:start + chunk_size]
            inputs = _to_devices(_chunk_inputs(plan, members, chunk_size), sharding, len(devices))
            started = _time.time()
            raw = _to_host(fn(inputs))
            seconds = _time.time() - started
            chunk_id = chunk_base + computed
            results.record(raw, members, chunk_id)
            results.save()
            _report_chunk(bar, on_chunk, store, members, chunk_id, seconds)
    finally:
        if bar is not None:
            bar.close()


def _check_same_chunks(fingerprint, batching, devices, chunk_size, planned, chunk_base):
    """With several processes: ValueError on every process unless all are about to compute the same chunks.

    ``planned``: the members this run computes. Each process fills its own shards from its own list;
    processes that read different files (a path that is not shared, a stale copy) or got different
    arguments would otherwise store one member's results under another's index."""
    if jax.process_count() == 1:
        return
    work = json.dumps([fingerprint, batching, [d.id for d in devices], int(chunk_size), planned.tolist(), chunk_base])
    mine = np.frombuffer(hashlib.sha256(work.encode()).digest(), dtype=np.int32)
    every = np.asarray(multihost_utils.process_allgather(mine))
    if not np.all(every == every[0]):
        raise ValueError("the processes of this job would compute different members (different sweep arguments, or "
                         "they read different copies of the output file): every process must call run_sweep with "
                         "the same arguments and see the same out_path (docs/multihost.md)")


def _chunk_inputs(plan: _SweepPlan, members: np.ndarray, chunk_size: int):
    """(r0, z0, physics, dts, levels, restarts), or (r0, z0, physics, pulses) with error-controlled steps,
    of ``members``, padded to chunk_size with copies of the last one."""
    padded = np.concatenate([members, np.full(chunk_size - len(members), members[-1])])
    physics, drive = (jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[padded]), tree)
                      for tree in (plan.physics, plan.drives))
    if plan.numerics.adaptive:
        return plan.r0[padded], plan.z0[padded], physics, drive
    return (plan.r0[padded], plan.z0[padded], physics, plan.dts[padded], plan.levels[padded],
            plan.restarts[padded])


def _report_chunk(bar, on_chunk, store, members, chunk_id, seconds):
    """After a saved chunk: advance the progress bar (if any), then call on_chunk (if any)."""
    done = int(np.sum(store["done"]))
    if bar is not None:
        bad = int(np.sum(store["status"][members] != 0))
        bar.update(done, note=f"chunk {chunk_id}: {len(members)} members in {seconds:.1f} s, {bad} failed")
    if on_chunk is not None:
        on_chunk(dict(chunk=chunk_id, members=members.copy(), seconds=seconds, done=done, total=len(store["done"])))
