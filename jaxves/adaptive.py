"""Error-controlled time steps (``Numerics(rtol=...)``): the step of ``jaxves.integrate`` under a
local error estimate and a PI step-size controller, in a ``lax.while_loop`` (members of a vmap
batch step independently).

Local error of a step t_n -> t_{n+1} = t_n + h, from the step itself, by Milne's device (Hairer,
Norsett & Wanner, *Solving ODEs I*, III.7): the quadratic extrapolation P through the step ends
t_{n-2}, t_{n-1}, t_n has error h^3 x''' and BDF2 (2/9) h^3 x''', so est = (2/11) (x_{n+1} - P), on
the shape (r, z) and the TMP at every node (P carried to the new labels where the step relabels).
A pulse segment starts with an SBDF1 step (the field jumps) of min(switch_start * dt,
sqrt(atol + rtol)) (its local error h^2 x''/2 within the tolerance for |x''| <= 2); its second
step has no three step ends on the segment and takes half its departure from the line through
the two as est (a first-order bound). A step that relabels the nodes is not checked: it carries
their spatial interpolation error, which a shorter step does not reduce.

err = RMS over the nodes of est / (atol + rtol |x|); the step is accepted when err <= 1. The next
step is h clip(0.9 err^(-0.7/3) err_prev^(0.4/3), 0.2, 2) (the PI controller of Gustafsson 1991;
Hairer & Wanner, *Solving ODEs II*, IV.2), without growth after a rejection, at most numerics.dt
and a waveform's time_scale / STEPS_PER_SCALE; the growth bound 2 keeps variable-step BDF2
zero-stable (ratio < 1 + sqrt(2)). Steps land on every pulse switch (the step before one is halved
rather than leave a sliver) and on t_end. A step that fails (non-finite values, axis crossing,
drift past the guard) is retried 5x shorter; below MIN_STEP times the largest step it is taken and the run
stops with STATUS_COLLAPSE (or STATUS_RESOLUTION where the shape has sharpened to the node spacing);
after numerics.max_steps attempts the run stops with STATUS_STEPS.

Not used: the change of area and volume in a step, which the exact flow conserves (Quaife & Biros
2016, J. Comput. Phys. 306, use these drifts as error estimators). Tried as a second estimator, it
cost 3x the steps at rtol = 1e-7 for no smaller error (UP(t_m), n = 24: 2780 steps and AR error
7.6e-5 with it, 896 and 9.3e-5 without): the per-step area change of this tension-constrained step
does not shrink like its local error. The drift guards (numerics.max_area_drift) still stop a run.

Derivatives: forward mode (``jax.jvp``, ``jax.jacfwd``) differentiates the steps taken (the
controller's proposals are under ``lax.stop_gradient``, as in diffrax); reverse mode does not pass a
``lax.while_loop``: take the fixed steps (rtol = 0) for ``jax.grad``.
"""
from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .integrate import STATUS_COLLAPSE, STATUS_OK, STATUS_RESOLUTION, STATUS_STEPS, State, relabelled_history
from .pulses import Pulse

#: the error ratio of BDF2 and of the quadratic predictor, (2/9) / (1 + 2/9) (module docstring)
MILNE = 2.0 / 11.0
#: PI controller: exponents on err and err_prev (order 2, k = 3), safety, bounds on the step ratio
PI_ERR, PI_PREV, SAFETY, SHRINK, GROW = 0.7 / 3.0, 0.4 / 3.0, 0.9, 0.2, 2.0
#: errors below this count as it (the controller's factors stay finite)
ERR_FLOOR = 1e-6
#: a step of a smooth waveform spans at most its time_scale / STEPS_PER_SCALE
STEPS_PER_SCALE = 8
#: the smallest step, relative to the largest, before a failing step stops the run
MIN_STEP = 1e-7


class Control(eqx.Module):
    """The controller's carry: next step, last accepted error, the step end t_{n-2} (fields on the
    current labels) for Milne's predictor, steps since the last restart, the restart flag of the
    next step, accepted and rejected steps."""

    dt: jax.Array
    err_prev: jax.Array
    older: jax.Array
    t_older: jax.Array
    since_restart: jax.Array
    restart: jax.Array
    accepted: jax.Array
    rejected: jax.Array


class Limits(eqx.Module):
    """The tolerances and step bounds of a run (array leaves: one compiled program serves every
    tolerance and dt); ``limits(drive, numerics)`` builds them."""

    rtol: jax.Array
    atol: jax.Array
    largest: jax.Array
    first: jax.Array
    max_steps: int = eqx.field(static=True)

    def tol(self, x):
        return self.atol + self.rtol * x


def limits(drive, numerics) -> Limits:
    """numerics' tolerances; the largest step numerics.dt, capped at a waveform's time_scale /
    STEPS_PER_SCALE; the first step of every segment switch_start * dt, at most sqrt(atol + rtol)
    (the local error h^2 x''/2 of its first-order step within the tolerance for |x''| <= 2)."""
    f64 = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
    return Limits(rtol=f64(numerics.rtol), atol=f64(numerics.atol),
                  largest=jnp.minimum(numerics.dt, f64(drive.time_scale) / STEPS_PER_SCALE),
                  first=jnp.minimum(numerics.switch_start * numerics.dt, jnp.sqrt(numerics.atol + numerics.rtol)),
                  max_steps=numerics.max_steps)


def start_control(lim: Limits, hist) -> Control:
    """The controller at the start of a run (the first step: lim.first, SBDF1); its leaves strongly typed,
    as the controller a chunk returns (``jaxves.simulate``'s next chunk then reuses the compiled program)."""
    i0 = jnp.asarray(0, jnp.int32)
    return Control(dt=jnp.asarray(lim.first, jnp.float64), err_prev=jnp.asarray(1.0, jnp.float64), older=hist.prev,
                   t_older=hist.t_prev, since_restart=i0, restart=jnp.asarray(True), accepted=i0, rejected=i0)


def step_level(drive, t0, t1):
    """The field level of the step (t0, t1], as the fixed steps take it (``Pulse.step_times``,
    ``Drive.step_values``): a pulse at its level on the step (at the step end with a rise time),
    waveforms at the step end."""
    if isinstance(drive, Pulse):
        return drive.amplitude(0.5 * (t0 + t1) if drive.rise_time == 0 else t1)
    return drive.step_values(t0, t1)


def _next_step(t, proposal, t_stop, switch_times, eps):
    """(step, lands on a switch): the proposal, cut to land on the next switch or t_stop, halved
    where it would leave less than itself before it."""
    later = switch_times > t + eps
    t_switch = jnp.min(jnp.where(later, switch_times, jnp.inf), initial=jnp.inf)
    target = jnp.minimum(t_switch, t_stop)
    room = target - t
    step = jnp.where(room <= proposal * (1 + 1e-9), room, jnp.where(room < 2.0 * proposal, 0.5 * room, proposal))
    return step, (room <= proposal * (1 + 1e-9)) & (target == t_switch)


def _predictor(ctrl, hist, t1):
    """Quadratic Lagrange extrapolation of the fields at t_{n-2}, t_{n-1}, t_n to t1."""
    t_a, t_b, t_c = ctrl.t_older, hist.t_prev, hist.t_now
    safe = lambda d: jnp.where(d == 0.0, 1.0, d)  # noqa: E731 (unused weights where the points coincide)
    w_a = (t1 - t_b) * (t1 - t_c) / safe((t_a - t_b) * (t_a - t_c))
    w_b = (t1 - t_a) * (t1 - t_c) / safe((t_b - t_a) * (t_b - t_c))
    w_c = (t1 - t_a) * (t1 - t_b) / safe((t_c - t_a) * (t_c - t_b))
    return w_a * ctrl.older + w_b * hist.prev + w_c * hist.now


def error_ratio(lim: Limits, stepper, ctrl, hist, out, t1):
    """err of the step (module docstring): <= 1 accepts it."""
    tol = lim.tol
    # the quadratic predictor, and the line through the last two step ends (second step of a
    # segment: half its departure is the local error of a first-order step, an overestimate for
    # SBDF2; the first step is sized by limits()), on the labels of the new state
    span = jnp.where(hist.t_now > hist.t_prev, hist.t_now - hist.t_prev, 1.0)
    line = hist.now + (hist.now - hist.prev) * (t1 - hist.t_now) / span
    guesses = jnp.stack([_predictor(ctrl, hist, t1), line])
    guesses = jax.lax.cond(out.relabelled, lambda g: relabelled_history(stepper, g, out.angles), lambda g: g, guesses)
    new = out.fields[:3]
    scale = tol(jnp.maximum(jnp.abs(new), jnp.abs(hist.now[:3])))
    milne = jnp.sqrt(jnp.mean((MILNE * (new - guesses[0, :3]) / scale) ** 2))
    first_order = jnp.sqrt(jnp.mean((0.5 * (new - guesses[1, :3]) / scale) ** 2))
    estimate = jnp.where(ctrl.since_restart >= 2, milne, jnp.where(ctrl.since_restart == 1, first_order, 0.0))
    # a step that relabels the nodes carries their spatial interpolation error, which a shorter
    # step does not reduce: it is taken as the controller proposed it
    return jnp.where(out.relabelled, 0.0, estimate)


def advance_adaptive(stepper, drive, lim: Limits, state: State, hist, ctrl: Control, t_stop, save, save_step,
                     record=None, until=jnp.inf, budget=None):
    """Error-controlled steps from (state, hist, ctrl) until t_stop (the last step lands on it), a
    failure or lim.max_steps attempts in all (ctrl counts them); a chunk of a longer run also stops
    after the step that passes ``until`` (without landing on it: the steps are those of one call)
    or after ``budget`` attempts. ``save_step(save, hist, state_before, state, out, level, restart)
    -> (save, hist)`` writes the dense output of an accepted step; ``record = (write, rows)``, with
    ``write(rows, index, state, level) -> rows``, the per-step outputs of this call (or None).
    Returns (state, hist, ctrl, save, rows)."""
    switch_times = jnp.asarray(drive.switch_times, jnp.float64)
    rows = None if record is None else record[1]
    attempts0, accepted0 = ctrl.accepted + ctrl.rejected, ctrl.accepted
    budget = lim.max_steps if budget is None else budget

    def going(carry):
        state, _, ctrl, _, _ = carry
        eps = 1e-12 * (1.0 + jnp.abs(t_stop))
        attempts = ctrl.accepted + ctrl.rejected
        return ((state.t < t_stop - eps) & (state.t < until) & (state.status == STATUS_OK)
                & (attempts < lim.max_steps) & (attempts - attempts0 < budget))

    def attempt(carry):
        state, hist, ctrl, save, rows = carry
        eps = 1e-12 * (1.0 + jnp.abs(state.t))
        h, on_switch = _next_step(state.t, jnp.minimum(ctrl.dt, lim.largest), t_stop, switch_times, eps)
        level = step_level(drive, state.t, state.t + h)
        new_state, out = stepper(state, h, level, ctrl.restart)
        failed = new_state.status != STATUS_OK
        err = jnp.where(failed, jnp.inf, jnp.maximum(
            error_ratio(lim, stepper, ctrl, hist, out, state.t + h), ERR_FLOOR))
        too_small = SHRINK * h < MIN_STEP * lim.largest
        # at the smallest step a step is taken as it is: a failing one stops the run with its status
        accept = (err <= 1.0) | too_small
        factor = jnp.where(err <= 1.0, SAFETY * err**-PI_ERR * ctrl.err_prev**PI_PREV,
                           SAFETY * err ** (-1.0 / 3.0))
        factor = jnp.clip(jnp.where(failed, SHRINK, factor), SHRINK, jnp.where(err <= 1.0, GROW, 1.0))
        proposal = jax.lax.stop_gradient(jnp.where(on_switch & accept, lim.first, h * factor))
        out_taken = eqx.tree_at(lambda o: (o.advanced, o.relabelled), out,
                                (out.advanced & accept, out.relabelled & accept))
        kept = jax.tree_util.tree_map(lambda x, y: jnp.where(accept, x, y), new_state, state)
        collapsed = too_small & failed & (new_state.status != STATUS_RESOLUTION)
        kept = eqx.tree_at(lambda s: s.status, kept, jnp.where(collapsed, STATUS_COLLAPSE, kept.status).astype(jnp.int32))
        older = jax.lax.cond(out_taken.relabelled, lambda f: relabelled_history(stepper, f, out.angles), lambda f: f,
                             hist.prev)
        save, new_hist = save_step(save, hist, state, kept, out_taken, level, ctrl.restart)
        moved = out_taken.advanced
        ctrl = Control(
            dt=proposal, err_prev=jnp.where(moved, err, ctrl.err_prev),
            older=jnp.where(moved, older, ctrl.older), t_older=jnp.where(moved, hist.t_prev, ctrl.t_older),
            since_restart=jnp.where(moved, jnp.where(ctrl.restart, 1, ctrl.since_restart + 1), ctrl.since_restart),
            restart=jnp.where(accept, on_switch, ctrl.restart),
            accepted=ctrl.accepted + moved, rejected=ctrl.rejected + ~accept)
        if rows is not None:
            rows = jax.tree_util.tree_map(lambda a, b: jnp.where(moved, a, b),
                                          record[0](rows, ctrl.accepted - accepted0 - 1, kept, level), rows)
        return kept, new_hist, ctrl, save, rows

    state, hist, ctrl, save, rows = jax.lax.while_loop(going, attempt, (state, hist, ctrl, save, rows))
    exhausted = ((state.status == STATUS_OK) & (state.t < t_stop - 1e-12 * (1.0 + jnp.abs(t_stop)))
                 & (ctrl.accepted + ctrl.rejected >= lim.max_steps))
    state = eqx.tree_at(lambda s: (s.status, s.fail_time), state,
                        (jnp.where(exhausted, STATUS_STEPS, state.status).astype(jnp.int32),
                         jnp.where(exhausted, state.t, state.fail_time)))
    return state, hist, ctrl, save, rows
