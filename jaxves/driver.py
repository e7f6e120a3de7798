"""``simulate``: the convenient host-side driver around the core of ``jaxves.solve``.

It runs the same compiled core (``solver.advance``: the same step, the same dense
output) in chunks of frames, so that it can show progress, hand every finished
chunk to a callback (incremental saving) and stop with the partial result when a
run goes unstable. Frames are saved at the exact times k * save_every (dense
output, not the nearest step) and at t_end; the scalars at every step.
"""
from __future__ import annotations

import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from . import checkpoint as checkpoints
from . import adaptive, compilation, fieldmodel, outputs
from ._checks import check_float_array, check_range, require_x64
from .config import Numerics, Physics
from .diagnostics import Result
from .geometry import Shape, reduced_volume
from .integrate import STATUS_MESSAGES, STATUS_OK, initial_state, make_step
from .progress import ProgressBar
from .shapes import initial_shape
from .solver import (advance, advance_adaptive, field_drive, plan_steps, prepare, start_fields, start_history,
                     step_ramp)

__all__ = ["simulate", "SimulationError", "frame_times"]


class SimulationError(RuntimeError):
    """A run went unstable; ``result`` holds everything computed up to the failure."""

    def __init__(self, message: str, result):
        super().__init__(message)
        self.result = result


def frame_times(t_end: float, save_every: float) -> np.ndarray:
    """The frame times after t = 0: every multiple of save_every up to t_end, and t_end."""
    k = int(np.floor(t_end / save_every * (1 + 1e-12)))
    times = save_every * np.arange(1, k + 1)
    if not times.size or times[-1] < t_end * (1 - 1e-12):
        times = np.append(times, t_end)
    return np.minimum(times, t_end)


def _chunks(step_ends: np.ndarray, times: np.ndarray, steps_per_chunk: int, frames_per_chunk: int):
    """[(first step, end step, frame times)]: at most steps_per_chunk steps and frames_per_chunk
    frames a chunk (a chunk with more frames ends with the step that covers its last one)."""
    out, begin, done = [], 0, 0
    while begin < step_ends.size:
        end = min(begin + steps_per_chunk, step_ends.size)
        t_last = step_ends[end - 1] * (1 + 1e-12) if end < step_ends.size else np.inf
        count = int(np.searchsorted(times, t_last, side="right")) - done
        if count > frames_per_chunk:
            count = frames_per_chunk
            end = int(np.searchsorted(step_ends, times[done + count - 1] * (1 - 1e-12))) + 1
        out.append((begin, end, times[done:done + count]))
        begin, done = end, done + count
    return out


@compilation.jit(compile=compilation.ONCE)
def _start(stepper, shape, level):
    """Initial state, history, node fields and scalars, and the reduced volume (one program)."""
    state, hist, fields = start_fields(stepper, shape, level)
    scalars = outputs.scalars(shape.r, shape.z, state.phi, level, state.log_pores, stepper.physics.poration)
    return state, hist, fields, scalars, reduced_volume(shape)


def _start_structure(shape, fields):
    """The t = 0 state and its history from ``fields`` (the start's node fields): what ``_start`` returns
    first, without its electrostatics (``jax.eval_shape`` of it gives their shapes and types cheaply)."""
    state = initial_state(shape)
    return state, start_history(state, fields)


def _checked(shape, physics, numerics, t_end):
    """(shape, physics with array leaves, numerics) after the checks made before any compile."""
    require_x64()
    numerics = Numerics() if numerics is None else numerics
    if not isinstance(numerics, Numerics):
        raise TypeError("numerics must be a jaxves.Numerics")
    if not isinstance(physics, Physics):
        raise TypeError("physics must be a jaxves.Physics")
    check_range("t_end", t_end, 0.0, 1e6, low_open=True)
    if shape is None:
        shape = initial_shape(float(physics.nu), numerics.n)
    if not isinstance(shape, Shape):
        raise TypeError("shape must be a jaxves.Shape (e.g. jaxves.initial_shape(nu, n))")
    shape, numerics = prepare(shape, numerics)
    # array leaves, so that a new beta or chi reuses the compiled program
    physics = jax.tree.map(lambda x: check_float_array(x, "physics"), physics)
    return shape, physics, numerics


def simulate(shape, physics, pulse, t_end, numerics=None, save_every=None, *, throw=True,
             progress=None, steps_per_chunk=200, frames_per_chunk=25, on_chunk=None, checkpoint=None) -> Result:
    """Simulate the electrohydrodynamics of a vesicle from ``shape`` until ``t_end`` (host driver).

    Arguments:
        shape: initial Shape (resampled to numerics.n), or None for
            ``initial_shape(physics.nu, numerics.n)`` (stress-free prolate).
        physics: jaxves.Physics; pulse: a jaxves.pulses.Pulse; t_end: end time.
        numerics: jaxves.Numerics (n, dt, scheme, ...); defaults if None.
        save_every: simulated time between saved frames (default t_end/200); frames
            are computed at exactly these times (dense output) and at t_end.
        throw: raise SimulationError (carrying the partial Result) if the run goes
            unstable; otherwise warn and return the partial Result with status != 0.
        progress: callable(t_done, t_end) called between chunks, or True for
            ``jaxves.progress.ProgressBar`` on stderr.
        steps_per_chunk, frames_per_chunk: at most this many steps and frames per compiled
            chunk (the unit of progress and saving); the compiled chunk depends on these and
            on numerics, not on dt, t_end or the pulse.
        on_chunk: callable(partial_result) called after every chunk (incremental saving).
        checkpoint: path of a checkpoint file (``jaxves.checkpoint``), or None: the whole integrator
            state is written there after every chunk, and a run that finds the file continues from it,
            bitwise identical to an uninterrupted run (a checkpoint of other inputs is refused); the
            file is removed when the run ends (complete or stopped).
    Returns: diagnostics.Result.
    Raises: ValueError for bad input (before any compile); SimulationError.
    """
    shape, physics, numerics = _checked(shape, physics, numerics, t_end)
    t_end = float(t_end)
    save_every = t_end / 200 if save_every is None else float(save_every)
    check_range("save_every", save_every, 0.0, low_open=True)
    check_range("steps_per_chunk", steps_per_chunk, 1)
    check_range("frames_per_chunk", frames_per_chunk, 1)
    numerics = fieldmodel.resolve(shape, physics, pulse, t_end, numerics)
    pulse_steps, omega = field_drive(pulse, numerics)
    if numerics.adaptive:
        if checkpoint is not None:
            raise ValueError("checkpoint needs planned fixed steps (numerics.rtol = 0)")
        level0 = adaptive.step_level(pulse_steps, jnp.asarray(0.0), jnp.asarray(0.0))
    else:
        n_steps = plan_steps(pulse_steps, t_end, numerics)
        _, dts, levels = (np.asarray(x) for x in pulse_steps.step_times(t_end, n_steps, step_ramp(pulse_steps, numerics)))
        restarts = pulse_steps.restarts(n_steps)
        level0 = levels[0]
    numerics = compilation.chosen(numerics, None if numerics.adaptive else dts.size)
    stepper = make_step(physics, numerics, omega=omega)
    times = frame_times(t_end, save_every)
    steps_per_chunk, frames_per_chunk = int(steps_per_chunk), int(frames_per_chunk)
    # the first chunk's program compiles on another core while the start is computed (on blank inputs of
    # the start's shapes and types: the t = 0 state and its history, without the electrostatics)
    nodes = jax.ShapeDtypeStruct((len(outputs.NODES), numerics.n + 1), jnp.float64)
    blank_state, blank_hist = (jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), x)
                               for x in jax.eval_shape(_start_structure, shape, nodes))
    if numerics.adaptive:
        lim, slots = adaptive.limits(pulse_steps, numerics), _adaptive_slots(numerics, save_every, frames_per_chunk)
        first = (_adaptive_chunk,) + _adaptive_chunk_inputs(stepper, pulse_steps, lim, blank_state, blank_hist, None,
                                                            t_end, times[:slots], frames_per_chunk, slots,
                                                            steps_per_chunk)
    else:
        first = (advance,) + _fixed_chunk_inputs(stepper, blank_state, blank_hist, dts, levels, restarts, 0,
                                                 min(steps_per_chunk, dts.size), times[:0], steps_per_chunk,
                                                 frames_per_chunk)
    ahead = compilation.compile_ahead(*first)
    state, hist, fields0, scalars0, nu_shape = _start(stepper, shape, level0)
    if abs(float(nu_shape) - float(physics.nu)) > 1e-3:
        warnings.warn(f"the initial shape has reduced volume {float(nu_shape):.4f}, physics.nu = {float(physics.nu):.4f}")
    metadata = dict(pulse=pulse.describe(), t_end=t_end, n=numerics.n, dt=numerics.dt, scheme=numerics.scheme,
                    symmetry=numerics.symmetry, field_model=numerics.field_model, compile=numerics.compile,
                    **(dict(rtol=numerics.rtol, atol=numerics.atol) if numerics.adaptive else dict(steps=int(dts.size))))
    if physics.poration is not None:
        metadata["poration"] = dict(resting_density=physics.poration.resting_density, volts=physics.poration.volts)
    record = Record(scalars0, np.asarray(fields0), float(level0), metadata)
    bar = ProgressBar(t_end) if progress is True else progress

    def after_chunk(state):
        if bar is not None:
            bar(float(state.t), t_end)
        if on_chunk is not None:
            on_chunk(record.result(state))

    ahead.join()
    if numerics.adaptive:
        state = _run_adaptive(stepper, pulse_steps, lim, slots, state, hist, t_end, times, record, after_chunk,
                              steps_per_chunk, frames_per_chunk)
    else:
        state = _run_fixed(stepper, shape, physics, numerics, state, hist, dts, levels, restarts, times, record,
                           after_chunk, steps_per_chunk, frames_per_chunk, checkpoint)
    if progress is True:
        bar.close()
    result = record.result(state)
    if result.status != STATUS_OK and throw:
        raise SimulationError(result.message, result)
    if result.status != STATUS_OK:
        warnings.warn(result.message)
    elif result.warning:
        warnings.warn(result.warning)
    return result


def _run_fixed(stepper, shape, physics, numerics, state, hist, dts, levels, restarts, times, record, after_chunk,
               steps_per_chunk, frames_per_chunk, checkpoint):
    """The planned steps in compiled chunks (checkpointed after every chunk where asked); the final state."""
    chunks = _chunks(np.cumsum(dts), times, steps_per_chunk, frames_per_chunk)
    key = checkpoints.fingerprint(shape, physics, checkpoints.settings(numerics), dts, levels, restarts, times,
                                  (steps_per_chunk, frames_per_chunk)) if checkpoint is not None else ""
    first = 0
    if checkpoint is not None and os.path.exists(checkpoint):
        first, (state, hist), recorded = checkpoints.load(checkpoint, key, (state, hist))
        record.restore(recorded)
    for index, (begin, end, group) in enumerate(chunks[first:], start=first):
        if int(state.status) != STATUS_OK:
            break
        state, hist, rows, row_levels, scalars = advance(*_fixed_chunk_inputs(
            stepper, state, hist, dts, levels, restarts, begin, end, group, steps_per_chunk, frames_per_chunk))
        record.add(scalars, end - begin, group, rows, row_levels)
        if checkpoint is not None:
            checkpoints.save(checkpoint, key, index + 1, (state, hist), record.arrays())
        after_chunk(state)
    if checkpoint is not None and os.path.exists(checkpoint):
        os.remove(checkpoint)
    return state


def _fixed_chunk_inputs(stepper, state, hist, dts, levels, restarts, begin, end, group, steps_per_chunk,
                        frames_per_chunk):
    """The arguments of ``advance`` for the planned steps begin:end and the frame times ``group``
    (padded to the chunk's fixed sizes: dt = 0 steps, frames at infinity)."""
    pad = steps_per_chunk - (end - begin)
    save_ts = np.concatenate([group, np.full(frames_per_chunk - group.size, np.inf)])
    # numpy arrays: the program takes them as they are (jnp.asarray would compile a program per shape)
    return (stepper, state, hist, np.pad(dts[begin:end], (0, pad)), np.pad(levels[begin:end], (0, pad)),
            np.pad(restarts[begin:end], (0, pad)), save_ts, True, steps_per_chunk)


def _adaptive_chunk_inputs(stepper, drive, lim, state, hist, ctrl, t_end, window, frames_per_chunk, slots,
                           steps_per_chunk):
    """The arguments of ``_adaptive_chunk`` that save the frames at the times ``window`` (``slots`` of
    them, padded with infinity): the chunk ends after the step that passes the frames_per_chunk-th;
    ctrl None: the control's start."""
    save_ts = np.concatenate([window, np.full(slots - window.size, np.inf)])
    until = float(window[:frames_per_chunk][-1]) if window.size else np.inf
    ctrl = adaptive.start_control(lim, hist) if ctrl is None else ctrl
    return (stepper, drive, lim, state, hist, ctrl, jnp.asarray(t_end), jnp.asarray(until), jnp.asarray(save_ts),
            steps_per_chunk)


def _adaptive_slots(numerics, save_every, frames_per_chunk) -> int:
    """Frames an error-controlled chunk saves: frames_per_chunk, and those its last step (at most
    numerics.dt long) can pass beyond them."""
    return frames_per_chunk + int(np.ceil(numerics.dt / save_every)) + 1


def _run_adaptive(stepper, drive, lim, slots, state, hist, t_end, times, record, after_chunk, steps_per_chunk,
                  frames_per_chunk):
    """Error-controlled steps (``jaxves.adaptive``, limits ``lim``) in compiled chunks of at most
    steps_per_chunk attempts, each ending after the step that passes its frames_per_chunk-th frame time
    and saving ``slots`` frames (``_adaptive_slots``: the later ones that step passes too): the steps
    are those of ``jaxves.solve`` with the same numerics; the final state."""
    ctrl = None
    done = 0
    while int(state.status) == STATUS_OK and float(state.t) < t_end * (1 - 1e-12):
        window = times[done:done + slots]
        state, hist, ctrl, rows, row_levels, scalars, accepted = _adaptive_chunk(*_adaptive_chunk_inputs(
            stepper, drive, lim, state, hist, ctrl, t_end, window, frames_per_chunk, slots, steps_per_chunk))
        reached = int(np.sum(window <= float(state.t) * (1 + 1e-12)))
        record.add(scalars, int(accepted), window[:reached], rows, row_levels)
        done += reached
        after_chunk(state)
    return state


@compilation.stepping
def _adaptive_chunk(stepper, drive, lim, state, hist, ctrl, t_end, until, save_ts, budget):
    """One chunk of ``_run_adaptive``: (state, hist, ctrl, rows, row_levels, per-step scalars, accepted)."""
    accepted0 = ctrl.accepted
    state, hist, ctrl, rows, row_levels, scalars = advance_adaptive(
        stepper, drive, lim, state, hist, ctrl, t_end, save_ts, budget, until=until, budget=budget)
    return state, hist, ctrl, rows, row_levels, scalars, ctrl.accepted - accepted0

class Record:
    """The host-side record of a simulate run: per-step scalars and frames, chunk by chunk."""

    def __init__(self, scalars0, fields0, level0, metadata):
        self.steps = {k: [np.atleast_1d(np.asarray(v))] for k, v in dict(t=0.0, **scalars0).items()}
        self.frame_t = [np.zeros(1)]
        self.frames = [fields0[None]]
        self.metadata = metadata

    def add(self, scalars, real_steps, times, rows, row_levels):
        """Append one chunk (its first ``real_steps`` steps and its frames at ``times``)."""
        for k, v in scalars.items():
            self.steps[k].append(np.asarray(v)[:real_steps])
        self.frame_t.append(times)
        self.frames.append(np.asarray(rows)[: times.size])

    def arrays(self) -> dict:
        """The record as {name: array} (steps_<scalar>, frame_t, frames), what a checkpoint stores."""
        return {**{f"steps_{k}": np.concatenate(v) for k, v in self.steps.items()},
                "frame_t": np.concatenate(self.frame_t), "frames": np.concatenate(self.frames)}

    def restore(self, arrays: dict) -> None:
        """Continue from the record ``arrays`` of :meth:`arrays`."""
        self.steps = {k: [arrays[f"steps_{k}"]] for k in self.steps}
        self.frame_t, self.frames = [arrays["frame_t"]], [arrays["frames"]]

    def result(self, state) -> Result:
        """The Result so far at the integrator ``state`` (a failed run: up to its last good step and the
        frames before it)."""
        status, fail_time = int(state.status), float(state.fail_time)
        steps = {k: np.concatenate(v) for k, v in self.steps.items()}
        t = steps["t"]
        moving = np.nonzero(np.diff(t) > 0)[0]
        valid = int(moving[-1] + 2) if moving.size else 1
        steps = {k: v[:valid] for k, v in steps.items()}
        frame_t, frames = np.concatenate(self.frame_t), np.concatenate(self.frames)
        keep = np.isfinite(frames[:, 1, 0]) & (frame_t <= t[valid - 1] * (1 + 1e-12))
        frame_t, frames = frame_t[keep], frames[keep]
        node = {name: frames[:, i] for i, name in enumerate(outputs.NODE_NAMES)}
        message = "ok" if status == STATUS_OK else f"stopped at t = {fail_time:.6g}: {STATUS_MESSAGES[status]}"
        return Result(t=steps["t"], **{k: steps[k] for k in outputs.SCALAR_NAMES},
                      frame_t=frame_t, shapes=np.stack([node["r"], node["z"]], axis=1), tmp=node["tmp"],
                      tension=node["tension"], tau_n=node["tau_n"], tau_t=node["tau_t"], log_pores=node["log_pores"],
                      status=status, fail_time=fail_time, message=message, metadata=dict(self.metadata),
                      peak_resolution=float(state.peak_resolution), peak_time=float(state.peak_time))

