"""The pure solver: ``solve(shape, physics, pulse, t_end, numerics, saveat) -> Solution``.

``solve`` is one pure function of its array inputs: it works under ``jax.jit``,
``jax.vmap`` (over Physics leaves, pulse parameters and initial shapes) and
``jax.grad`` / ``jax.jacfwd``. Every layer of the package runs it or its core
(``simulate`` runs the same core in chunks on the host; sweeps, pulse design,
validation and the benchmarks call ``solve``).

Steps are planned before tracing: ``plan_steps(pulse, t_end, numerics)`` gives the
static number of steps per pulse segment (graded steps after every switch, then
equal steps; ``jaxves.pulses``). Each segment is split in fixed proportions, so the
result is a smooth function of the switch times. Under ``jit``/``vmap``/``grad``
over pulse times, pass ``n_steps=plan_steps(...)`` computed from concrete pulses
(for a range of pulses: ``plan_steps(pulse, t_end, numerics, cover=[longest, ...])``,
the elementwise maximum, so that no segment's step grows much beyond numerics.dt).

Dense output (``SaveAt(ts=...)``, ``SaveAt(frames=...)``): the values at a requested
time t in (t_n, t_{n+1}] are the quadratic Lagrange interpolant through the step
ends t_{n-1}, t_n, t_{n+1} (interpolation error O(dt^3), below the O(dt^2) global
error of SBDF2), or the linear one through t_n, t_{n+1} where the scheme itself
restarts (first step of every pulse segment; O(dt^2), the order of the scheme).
Where a step relabels the nodes (equal arclength), the two earlier step ends are
carried to the new labels by the same spectral interpolation, so that the saved
values are on the labels of the state (a frame at a step end is that step's state). Scalars at the requested times are
computed from the interpolated shape and TMP.

Reverse mode is checkpointed: the steps are scanned in groups of ``checkpoint_every``
(default round(sqrt(steps))) under ``jax.checkpoint``, so memory grows like
groups + steps per group instead of like the number of steps.
"""
from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import adaptive, compilation, electric, fieldmodel, outputs, waveforms
from ._checks import check_range, is_concrete, require_x64
from .config import Numerics, Physics
from .geometry import Shape, with_resolution
from .integrate import (STATUS_MESSAGES, STATUS_OK, State, StepFields, initial_state, make_step, relabelled_history,
                        resolve_symmetry, sharpened_warning)
from .pulses import Pulse

__all__ = ["SaveAt", "Solution", "solve", "plan_steps"]

#: switches every piecewise-constant pulse is padded to for error-controlled steps (``Pulse.padded``):
#: DC, UP, BP and two-step pulses then share one compiled program
ADAPTIVE_SWITCHES = 2


class SaveAt(eqx.Module):
    """What ``solve`` saves.

    ts: times (sorted, in [0, t_end]) at which the scalar outputs (``outputs.SCALARS``:
        aspect ratio, TMP at the pole, area, ...) are saved by dense output; default: t_end.
    frames: times (sorted, in [0, t_end]) at which the node fields (``outputs.NODES``:
        shape, TMP, tension, tractions) are saved by dense output; default: none
        (``Solution.state`` holds the final shape and TMP).
    steps: also save the scalar outputs at the end of every step (``Solution.steps``).
    """

    ts: jax.Array | None = None
    frames: jax.Array | None = None
    steps: bool = eqx.field(static=True, default=False)


class Solution(eqx.Module):
    """Output of ``solve``; every leaf is an array (so a Solution comes out of ``vmap``).

    ts, ys: the save times of ``SaveAt.ts`` and {scalar name: values (len(ts),)};
    frame_ts, frames: the times of ``SaveAt.frames`` and {node field name: (len(frames), n+1)};
    steps: {'t' and scalar names: (steps,)} at every step end (padding steps repeat the last
    state), or None; state: the final integrator State (``state.shape``: the final Shape);
    status: integer STATUS_* code (0 ok; ``integrate.STATUS_MESSAGES``), one per vmap member;
    fail_time: time of the failed step (nan if none); steps_taken: steps that advanced;
    state.peak_resolution / state.peak_time: the largest curvature x node spacing over the steps and
    when (``warning``: set where it passed ``integrate.SHARPENED_LIMIT``);
    steps_rejected: steps the error control rejected (0 with fixed steps).
    After a failure the state stays at the last good step and later saved values are nan.
    With error-controlled steps (numerics.rtol > 0) ``steps`` has numerics.max_steps entries,
    nan after the last step.
    """

    ts: jax.Array
    ys: dict
    frame_ts: jax.Array
    frames: dict
    steps: dict | None
    state: State
    status: jax.Array
    fail_time: jax.Array
    steps_taken: jax.Array
    steps_rejected: jax.Array

    @property
    def ok(self) -> bool:
        """True when the run completed (host-side; one member)."""
        return int(self.status) == STATUS_OK

    @property
    def message(self) -> str:
        """'ok' or when and why the run stopped (host-side; one member)."""
        status = int(self.status)
        if status == STATUS_OK:
            return "ok"
        return f"stopped at t = {float(self.fail_time):.6g}: {STATUS_MESSAGES[status]}"

    @property
    def warning(self) -> str:
        """'' or the warning that the shape sharpened to about one node spacing (host-side; one member)."""
        return sharpened_warning(self.state.peak_resolution, self.state.peak_time)

    @property
    def sequence(self) -> str:
        """Prolate/oblate transition sequence of the aspect ratio (per step if saved, else at ts)."""
        from .diagnostics import transition_sequence

        series = self.steps["aspect_ratio"] if self.steps is not None else self.ys["aspect_ratio"]
        return transition_sequence(np.asarray(series))


def plan_steps(pulse, t_end, numerics: Numerics, cover=()) -> tuple:
    """Static steps per pulse segment for numerics.dt and its graded steps after switches
    (concrete pulse and t_end); with ``cover`` the elementwise maximum over those pulses too
    (same number of segments), for jit/vmap/grad over a range of pulse times. A smooth
    waveform (``jaxves.waveforms``) caps the step at its time_scale / numerics.steps_per_scale."""
    counts = np.asarray(_segment_steps(pulse, t_end, numerics))
    for other in cover:
        if other.n_segments != pulse.n_segments:
            raise ValueError(f"plan_steps: every pulse in cover must have {pulse.n_segments} segments "
                             f"like pulse, got {other.n_segments}")
        counts = np.maximum(counts, np.asarray(_segment_steps(other, t_end, numerics)))
    return tuple(int(c) for c in counts)


def step_numerics(pulse, numerics: Numerics) -> Numerics:
    """numerics with dt capped at the pulse's time_scale / steps_per_scale (concrete pulse)."""
    scale = pulse.time_scale
    if not is_concrete(scale):
        raise TypeError("the waveform's time scale is traced (jit/vmap/grad over a frequency or decay time): "
                        "compute n_steps = jaxves.plan_steps(...) outside and pass it to solve")
    dt = min(numerics.dt, float(scale) / numerics.steps_per_scale)
    return numerics if dt == numerics.dt else dataclasses.replace(
        numerics, dt=dt, switch_window=max(numerics.switch_window, dt) if numerics.switch_window else 0.0)


def field_drive(pulse, numerics: Numerics):
    """(the drive whose steps and levels the step takes, omega): the pulse itself and None, or for
    numerics.field_model = 'averaged' the envelope of its AC factor and 2 pi f
    (``waveforms.split_carrier``)."""
    if numerics.field_model != "averaged":
        return pulse, None
    envelope, frequency = waveforms.split_carrier(pulse)
    return envelope, 2.0 * jnp.pi * frequency


def _segment_steps(pulse, t_end, numerics):
    numerics = step_numerics(pulse, numerics)
    return pulse.steps(t_end, numerics.dt, numerics.ramp())


# ----------------------------------------------------------------------------
# the core: a scan over steps with dense output into a buffer of save rows
# ----------------------------------------------------------------------------
class History(eqx.Module):
    """The last two step ends (times and node fields (len(outputs.NODES), n+1)) for dense output; quadratic:
    whether the three-point interpolant is valid for the next step."""

    t_prev: jax.Array
    t_now: jax.Array
    prev: jax.Array
    now: jax.Array
    quadratic: jax.Array


def start_fields(stepper, shape: Shape, level):
    """(State, History) at t = 0 and the node fields there (tension nan: not yet solved)."""
    state = initial_state(shape)
    est = electric.solve_with_rule(shape, state.phi, level, stepper.physics, stepper.rule)
    fields = jnp.stack([shape.r, shape.z, state.phi, jnp.full_like(shape.r, jnp.nan), est.tau_n, est.tau_t,
                        state.log_pores])
    return state, start_history(state, fields), fields


def start_history(state: State, fields) -> History:
    """The history at t = 0: both step ends are the start's fields (no three-point interpolant yet)."""
    return History(t_prev=state.t, t_now=state.t, prev=fields, now=fields, quadratic=jnp.asarray(False))


def _weights(ts, hist: History, t1, quadratic):
    """Lagrange weights (w_prev, w_now, w_new) of the step ends at the times ts (M,)."""
    t_prev, t0 = hist.t_prev, hist.t_now
    h = jnp.where(t1 > t0, t1 - t0, 1.0)
    lin_now, lin_new = (t1 - ts) / h, (ts - t0) / h
    t_prev = jnp.where(quadratic, t_prev, t0 - h)  # a finite dummy node where the interpolant is linear
    q_prev = (ts - t0) * (ts - t1) / ((t_prev - t0) * (t_prev - t1))
    q_now = (ts - t_prev) * (ts - t1) / ((t0 - t_prev) * (t0 - t1 + (t1 == t0)))
    q_new = (ts - t_prev) * (ts - t0) / ((t1 - t_prev) * h)
    zero = jnp.zeros_like(ts)
    return (jnp.where(quadratic, q_prev, zero), jnp.where(quadratic, q_now, lin_now),
            jnp.where(quadratic, q_new, lin_new))


def _save_step(stepper, save, hist: History, state_before: State, state: State, out, level, restart):
    """Write the rows of the save times in (t_n, t_{n+1}] of this step; update the history.

    Where the step relabelled the nodes, the history is carried to the new labels first
    (``integrate.relabel_fields``), so the interpolant always lives on the labels of the new state.
    """
    rows, row_levels, save_ts = save
    t0, t1 = state_before.t, state.t
    # a time within round-off past the step end counts too (the sum of the steps may fall 1 ulp
    # short of t_end or of a switch); the next step, if any, overwrites it
    inside = (save_ts > t0) & (save_ts <= t1 + 1e-12 * (1.0 + jnp.abs(t1))) & out.advanced
    quadratic = hist.quadratic & ~restart
    w_prev, w_now, w_new = _weights(save_ts, hist, t1, quadratic)
    new = out.fields
    now = jnp.where(jnp.isnan(hist.now), new, hist.now)  # the tension is not known at t = 0
    prev = jnp.where(jnp.isnan(hist.prev), now, hist.prev)
    # both step ends relabelled in one call, stacked only where the step relabelled
    prev, now = jax.lax.cond(out.relabelled, lambda h: tuple(relabelled_history(stepper, jnp.stack(h), out.angles)),
                             lambda h: h, (prev, now))
    values = w_prev[:, None, None] * prev + w_now[:, None, None] * now + w_new[:, None, None] * new
    rows = jnp.where(inside[:, None, None], values, rows)
    row_levels = jnp.where(inside, level, row_levels)
    moved = out.advanced
    hist = History(t_prev=jnp.where(moved, t0, hist.t_prev), t_now=jnp.where(moved, t1, hist.t_now),
                   prev=jnp.where(moved, now, hist.prev), now=jnp.where(moved, new, hist.now),
                   quadratic=jnp.where(moved, True, hist.quadratic))
    return (rows, row_levels, save_ts), hist


def _idle(state: State):
    """A padding step (dt = 0): the state unchanged and nothing to save (skipped through lax.cond
    outside vmap, so padding costs nothing there)."""
    blank = jnp.zeros((len(outputs.NODES),) + state.r.shape, state.r.dtype)
    false = jnp.asarray(False)
    return state, StepFields(fields=blank, angles=jnp.zeros_like(state.r), relabelled=false, advanced=false)


def _step_scalars(stepper, state: State, level) -> dict:
    return dict(t=state.t, **outputs.scalars(state.r, state.z, state.phi, level, state.log_pores,
                                             stepper.physics.poration))


@compilation.stepping
def advance(stepper, state: State, hist: History, dts, levels, restarts, save_ts, record_steps: bool, group: int):
    """Run the steps (dts, levels, restarts) from (state, hist), with dense output at save_ts.

    dts, levels, restarts: (steps,) step sizes, field amplitudes at the step ends and the SBDF1
    restarts (``Pulse.restarts``), with steps a multiple of ``group`` (pad with dt = 0 no-ops);
    save_ts: (M,) sorted times (rows outside the run stay nan). Returns (state, hist,
    rows (M, len(outputs.NODES), n+1), row_levels (M,), per-step scalars {name: (steps,)} or None).
    The steps are scanned in groups of ``group`` under jax.checkpoint (reverse-mode memory).
    """
    n1 = state.r.shape[-1]
    save = (jnp.full(save_ts.shape + (len(outputs.NODES), n1), jnp.nan), jnp.full(save_ts.shape, jnp.nan),
            save_ts)

    def one_step(carry, x):
        state, hist, save = carry
        dt, level, restart = x
        new_state, out = jax.lax.cond(dt > 0, lambda s: stepper(s, dt, level, restart), _idle, state)
        save, hist = _save_step(stepper, save, hist, state, new_state, out, level, restart)
        scalars = _step_scalars(stepper, new_state, level) if record_steps else None
        return (new_state, hist, save), scalars

    @jax.checkpoint
    def one_group(carry, xs):
        return jax.lax.scan(one_step, carry, xs)

    xs = (dts.reshape(-1, group), levels.reshape(-1, group), restarts.reshape(-1, group))
    (state, hist, save), scalars = jax.lax.scan(one_group, (state, hist, save), xs)
    if record_steps:
        scalars = {k: v.reshape(-1) for k, v in scalars.items()}
    return state, hist, save[0], save[1], scalars


def rows_to_scalars(rows, row_levels, poration=None) -> dict:
    """The scalar outputs of saved rows (M, len(outputs.NODES), n+1)."""
    return jax.vmap(lambda r, level: outputs.scalars(r[0], r[1], r[2], level, r[outputs.LOG_PORES_ROW], poration))(rows, row_levels)


# ----------------------------------------------------------------------------
# the public entry point
# ----------------------------------------------------------------------------
def _times(values, name, t_end, default):
    """Save times as a float64 array (checked: sorted, in [0, t_end], when concrete)."""
    ts = jnp.atleast_1d(jnp.asarray(default if values is None else values, dtype=jnp.float64))
    if ts.ndim != 1:
        raise ValueError(f"saveat.{name} must be a 1-D array of times, got shape {ts.shape}")
    if is_concrete(ts) and is_concrete(t_end) and ts.size:
        v = np.asarray(ts)
        if not (np.all(np.isfinite(v)) and np.all(np.diff(v) >= 0)):
            raise ValueError(f"saveat.{name} must be finite and sorted, got {v.tolist()}")
        check_range(f"saveat.{name}", v, 0.0, float(t_end) * (1 + 1e-12))
    return ts


def _check_inputs(shape, physics, numerics, saveat):
    require_x64()
    if not isinstance(physics, Physics):
        raise TypeError("physics must be a jaxves.Physics")
    if not isinstance(numerics, Numerics):
        raise TypeError("numerics must be a jaxves.Numerics")
    if not isinstance(saveat, SaveAt):
        raise TypeError("saveat must be a jaxves.SaveAt")
    if not isinstance(shape, Shape):
        raise TypeError("shape must be a jaxves.Shape (e.g. jaxves.initial_shape(nu, n))")


def prepare(shape, numerics):
    """The initial shape at numerics.n and numerics with symmetry 'auto' resolved (concrete
    shapes; a traced shape under vmap or grad gets the general path)."""
    if is_concrete(shape.r):
        shape = with_resolution(shape, numerics.n)
        return shape, resolve_symmetry(shape, numerics)
    if shape.n != numerics.n:
        raise ValueError(f"a traced initial shape must have numerics.n = {numerics.n} intervals, got {shape.n}")
    # 'mirror' stays (the caller resolved it on the concrete shape, e.g. design.experiment)
    return shape, dataclasses.replace(numerics, symmetry="none") if numerics.symmetry == "auto" else numerics


def solve(shape: Shape, physics: Physics, pulse, t_end, numerics: Numerics | None = None,
          saveat: SaveAt | None = None, *, n_steps: tuple | None = None, checkpoint_every: int | None = None,
          throw: bool = False) -> Solution:
    """Simulate the vesicle from ``shape`` under ``pulse`` until ``t_end``; pure and differentiable.

    Arguments:
        shape: initial Shape (resampled to numerics.n when concrete; ``jaxves.initial_shape``).
        physics: jaxves.Physics (array leaves may be traced: vmap and grad over them).
        pulse: a jaxves.pulses.Pulse (switch times and levels may be traced).
        t_end: end time.
        numerics: jaxves.Numerics (default Numerics()).
        saveat: jaxves.SaveAt (default: the scalars at t_end).
        n_steps: static steps per pulse segment; default ``plan_steps(pulse, t_end, numerics)``
            (needs a concrete pulse and t_end: pass it under jit/vmap/grad over pulse times).
        checkpoint_every: steps per reverse-mode checkpoint (default round(sqrt(steps))).
        throw: raise (through equinox.error_if, also under jit) when the run fails, instead
            of returning status != 0.
    """
    numerics = Numerics() if numerics is None else numerics
    saveat = SaveAt() if saveat is None else saveat
    _check_inputs(shape, physics, numerics, saveat)
    if is_concrete(t_end):
        check_range("t_end", t_end, 0.0, 1e6, low_open=True)
    numerics = fieldmodel.resolve(shape, physics, pulse, t_end, numerics)
    pulse, omega = field_drive(pulse, numerics)
    if numerics.adaptive and n_steps is not None:
        raise ValueError("n_steps plans fixed steps; numerics.rtol > 0 takes error-controlled steps (pass one)")
    shape, numerics = prepare(shape, numerics)
    ts = _times(saveat.ts, "ts", t_end, t_end)
    frame_ts = _times(saveat.frames, "frames", t_end, np.zeros(0))
    if numerics.adaptive:
        if isinstance(pulse, Pulse):  # one compiled program for DC, UP, BP and two-step pulses
            pulse = pulse.padded(max(pulse.n_switches, ADAPTIVE_SWITCHES), t_end)
        numerics = compilation.chosen(numerics, None)
        sol = _solve_adaptive(make_step(physics, numerics, omega=omega), pulse, adaptive.limits(pulse, numerics), shape,
                              t_end, ts, frame_ts, saveat.steps)
        return _thrown(sol) if throw else sol
    n_steps = tuple(int(c) for c in (plan_steps(pulse, t_end, numerics) if n_steps is None else n_steps))
    if len(n_steps) != pulse.n_segments:
        raise ValueError(f"n_steps = {n_steps} must have one entry per pulse segment ({pulse.n_segments})")
    total = sum(n_steps)
    group = int(checkpoint_every) if checkpoint_every else max(1, int(round(math.sqrt(total))))
    _, dts, levels = pulse.step_times(t_end, n_steps, step_ramp(pulse, numerics))
    pad = -total % group
    dts, levels = jnp.pad(dts, (0, pad)), jnp.pad(levels, (0, pad))
    restarts = jnp.pad(jnp.asarray(pulse.restarts(n_steps)), (0, pad))
    stepper = make_step(physics, compilation.chosen(numerics, total), omega=omega)
    sol = _solve(stepper, shape, dts, levels, restarts, ts, frame_ts, saveat.steps, group, total)
    return _thrown(sol) if throw else sol


def _thrown(sol):
    return eqx.error_if(sol, sol.status != STATUS_OK, "jaxves.solve: the run went unstable or ran out of steps "
                        "(status != 0; integrate.STATUS_MESSAGES says why): reduce numerics.dt (or rtol) or "
                        "increase numerics.n, or pass throw=False to get the partial Solution")


def step_ramp(pulse, numerics):
    """The graded steps after switches at the pulse's step size (``step_numerics``; numerics' own
    when the time scale is traced), as ``plan_steps`` planned them."""
    return step_numerics(pulse, numerics).ramp() if is_concrete(pulse.time_scale) else numerics.ramp()


@compilation.stepping
def _solve(stepper, shape, dts, levels, restarts, ts, frame_ts, record_steps, group, total):
    level0 = levels[0]
    state, hist, fields0 = start_fields(stepper, shape, level0)
    save_ts = jnp.concatenate([ts, frame_ts])
    state, hist, rows, row_levels, steps = advance(stepper, state, hist, dts, levels, restarts, save_ts, record_steps,
                                                   group)
    if steps is not None:
        steps = {k: v[:total] for k, v in steps.items()}
    taken = jnp.sum((dts > 0) & (jnp.cumsum(dts) <= state.t * (1 + 1e-12)))
    return _solution(stepper, state, fields0, level0, ts, frame_ts, rows, row_levels, steps, taken, jnp.asarray(0))


@compilation.stepping
def _solve_adaptive(stepper, drive, lim, shape, t_end, ts, frame_ts, record_steps):
    """``_solve`` with error-controlled steps (``jaxves.adaptive``)."""
    level0 = adaptive.step_level(drive, jnp.asarray(0.0), jnp.asarray(0.0))
    state, hist, fields0 = start_fields(stepper, shape, level0)
    state, hist, ctrl, rows, row_levels, steps = advance_adaptive(
        stepper, drive, lim, state, hist, adaptive.start_control(lim, hist), t_end, jnp.concatenate([ts, frame_ts]),
        lim.max_steps if record_steps else 0)
    return _solution(stepper, state, fields0, level0, ts, frame_ts, rows, row_levels, steps, ctrl.accepted,
                     ctrl.rejected)


def advance_adaptive(stepper, drive, lim, state: State, hist: History, ctrl, t_stop, save_ts, record: int,
                     until=jnp.inf, budget=None):
    """Error-controlled steps (``adaptive.advance_adaptive``) from (state, hist, ctrl) with dense output at
    save_ts and, where record > 0, the per-step scalars of the first ``record`` accepted steps (nan after).
    Returns (state, hist, ctrl, rows (M, len(outputs.NODES), n+1), row_levels (M,), scalars or None)."""
    save = (jnp.full(save_ts.shape + hist.now.shape, jnp.nan), jnp.full(save_ts.shape, jnp.nan), save_ts)
    recorder = None
    if record:
        blank = {k: jnp.full((record,), jnp.nan) for k in _step_scalars(stepper, state, jnp.asarray(0.0))}

        def write(rows, index, state, level):
            return {k: rows[k].at[index].set(v) for k, v in _step_scalars(stepper, state, level).items()}

        recorder = (write, blank)
    state, hist, ctrl, save, steps = adaptive.advance_adaptive(
        stepper, drive, lim, state, hist, ctrl, t_stop, save, lambda *args: _save_step(stepper, *args), recorder,
        until=until, budget=budget)
    return state, hist, ctrl, save[0], save[1], steps


def _solution(stepper, state, fields0, level0, ts, frame_ts, rows, row_levels, steps, taken, rejected):
    """The Solution of a run's final state and saved rows (rows at t <= 0: the initial fields)."""
    save_ts = jnp.concatenate([ts, frame_ts])
    at_start = save_ts <= 0.0
    rows = jnp.where(at_start[:, None, None], fields0, rows)
    row_levels = jnp.where(at_start, level0, row_levels)
    m = ts.shape[0]
    frames = {name: rows[m:, i] for i, name in enumerate(outputs.NODE_NAMES)}
    return Solution(ts=ts, ys=rows_to_scalars(rows[:m], row_levels[:m], stepper.physics.poration), frame_ts=frame_ts,
                    frames=frames, steps=steps, state=state, status=state.status, fail_time=state.fail_time,
                    steps_taken=taken, steps_rejected=rejected)
