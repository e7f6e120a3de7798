"""Semi-implicit time stepping of the coupled charging and shape evolution.

One step from t^n to t^{n+1} = t^n + dt (variable-step SBDF2; SBDF1 when
omega = 0, i.e. at the first step and wherever the field level jumps, since
BDF2 across a kink of X(t) loses an order), omega = dt / dt_prev:

    gamma = (1 + 2 omega)/(1 + omega),  X^ = (1 + omega) X^n - omega^2/(1 + omega) X^{n-1},
    X* = (1 + omega) X^n - omega X^{n-1}   (extrapolated, frozen geometry).

On the frozen geometry X* (Veerapaneni et al. 2009, J. Comput. Phys. 228, 7233):
1. Charging, implicit in phi_m (linear on X*):
   (gamma phi^{n+1} - phi^)/dt = E_n,out(phi^{n+1}, e^{n+1}) - g phi^{n+1}.
2. Maxwell traction f_E from phi^{n+1} (explicit in the shape).
3. Stokes with the membrane force linearised about X* and the tension zeta as
   Lagrange multiplier of div_s u = 0 on X*:
       u = M [f_b(X*) + J (X^{n+1} - X*) + T(X*) zeta + beta f_E],  Div u = 0,
       u = (gamma X^{n+1} - X^)/dt,
   J = d/dX [f_b(X) + T(X) zeta^n] at X* (exact Jacobian by forward-mode AD):
   bending implicit, and the curvature on which the tension acts implicit too,
   at the previous step's tension zeta^n (the extra term is zeta^n J_T
   (X^{n+1} - X*) = O(dt^2), so the order is kept). With the tension acting on
   the frozen curvature only (J = J_b), the tension term is explicit in the
   shape, and high-wavenumber modes go unstable above dt ~ 1/(zeta k): BP(t_m,
   t_m) at n = 16 needed dt <= 0.025 (strongly tense membrane after the reversal).
4. Nodes move with the material (Lagrangian); when the spacing becomes
   uneven (max/min of ds/dalpha - 1 above numerics.reparametrize_threshold),
   every state array is relabelled to equal arclength of X^{n+1} by spectral
   interpolation, so phi_m stays attached to the material and the mesh stays
   near uniform. Relabelling only when needed avoids accumulating
   interpolation (aliasing) errors every step.
Failures (NaN, runaway area/volume drift, nodes crossing the axis) are carried
as a status code: the state freezes at the last good step.
"""
from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import electric, membrane, quadrature, spectral, stokes
from .geometry import (Shape, area, aspect_ratio, bending_energy, equal_arclength_angles, evaluate_shape, extents,
                       geometry, pole_to_pole_ratio, reduced_volume, volume)

STATUS_OK = 0
STATUS_NAN = 1
STATUS_AREA = 2
STATUS_VOLUME = 3
STATUS_CROSSING = 4
STATUS_MESSAGES = {
    STATUS_OK: "ok",
    STATUS_NAN: "non-finite values (numerical blow-up): reduce dt or increase n",
    STATUS_AREA: ("area drift above numerics.max_area_drift: reduce dt (the usual cause: a time-step error in "
                  "fast dynamics, strong fields or the first time unit after a switch), or increase n"),
    STATUS_VOLUME: ("volume drift above numerics.max_volume_drift: reduce dt (the usual cause: a time-step error "
                    "in fast dynamics, strong fields or the first time unit after a switch), or increase n"),
    STATUS_CROSSING: "the generating curve crossed the symmetry axis (self-intersection): increase n or reduce dt",
}


class State(eqx.Module):
    """Integrator state: current and previous shapes and potentials, current tension (arrays (n+1,))."""

    r: jax.Array
    z: jax.Array
    phi: jax.Array
    r_prev: jax.Array
    z_prev: jax.Array
    phi_prev: jax.Array
    zeta: jax.Array
    dt_prev: jax.Array
    level_prev: jax.Array
    t: jax.Array
    area0: jax.Array
    volume0: jax.Array
    status: jax.Array
    fail_time: jax.Array

    @property
    def shape(self) -> Shape:
        return Shape(self.r, self.z)


class StepOutput(eqx.Module):
    """Fields at the end of a step (saved per step: scalars; per frame: arrays)."""

    t: jax.Array
    aspect_ratio: jax.Array
    pole_ratio: jax.Array
    tmp_pole: jax.Array
    area: jax.Array
    volume: jax.Array
    energy: jax.Array
    level: jax.Array
    tension: jax.Array
    tau_n: jax.Array
    tau_t: jax.Array


def initial_state(shape: Shape, phi=None) -> State:
    """State at t = 0 (phi_m = 0 unless given); strongly typed so that chunks reuse one compile."""
    f64 = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    phi = jnp.zeros_like(shape.r) if phi is None else f64(phi)
    return State(
        r=shape.r, z=shape.z, phi=phi, r_prev=shape.r, z_prev=shape.z, phi_prev=phi, zeta=jnp.zeros_like(shape.r),
        dt_prev=f64(jnp.inf), level_prev=f64(jnp.nan), t=f64(0.0), area0=f64(area(shape)), volume0=f64(volume(shape)),
        status=jnp.asarray(STATUS_OK, dtype=jnp.int32), fail_time=f64(jnp.nan))


def resolve_symmetry(shapes, numerics):
    """Numerics with symmetry 'auto' replaced by 'mirror' when every initial shape is
    symmetric about z = 0 (to 1e-10), else 'none'; rejects 'mirror' for an asymmetric shape."""
    import dataclasses

    from .geometry import is_symmetric

    shapes = [shapes] if isinstance(shapes, Shape) else list(shapes)
    if numerics.symmetry == "none":
        return numerics
    symmetric = all(is_symmetric(s) for s in shapes)
    if numerics.symmetry == "mirror" and not symmetric:
        raise ValueError("numerics.symmetry = 'mirror' needs initial shapes symmetric about z = 0 "
                         "(r(pi - alpha) = r(alpha), z(pi - alpha) = -z(alpha)); use 'auto' or 'none'")
    return dataclasses.replace(numerics, symmetry="mirror" if symmetric else "none")


def step(state: State, dt, level, physics, numerics, rule: quadrature.Rule, unit_viscosity_ratio: bool):
    """Advance one step of length dt with field amplitude ``level``; returns (state, output)."""
    n1 = state.r.shape[-1]
    omega = dt / state.dt_prev if numerics.scheme == "sbdf2" else jnp.asarray(0.0)
    # restart with SBDF1 where the field level jumps: BDF2 across a kink in X(t) is only first order
    omega = jnp.where(jnp.isfinite(omega) & (level == state.level_prev), omega, 0.0)
    gamma = (1.0 + 2.0 * omega) / (1.0 + omega)
    c_now, c_prev = 1.0 + omega, omega**2 / (1.0 + omega)

    x_now = jnp.concatenate([state.r, state.z])
    x_prev = jnp.concatenate([state.r_prev, state.z_prev])
    x_hat = c_now * x_now - c_prev * x_prev
    x_star = (1.0 + omega) * x_now - omega * x_prev
    phi_hat = c_now * state.phi - c_prev * state.phi_prev
    frozen = Shape(x_star[:n1], x_star[n1:])
    geo = geometry(frozen)

    # 1-2. implicit charging and the Maxwell traction on the frozen shape
    #    (skipped, through lax.cond, while the field is off and the membrane is discharged:
    #    then phi_m stays 0 and there is no electric stress)
    layers = quadrature.layer_operators(rule, frozen, mirror=numerics.mirror)

    def charge(_):
        op = electric.operator(frozen, physics, rule, geo, layers)
        phi, phi_in, flux = op.implicit_charge(phi_hat, level, gamma, dt, physics.conductance)
        est = electric.fields(frozen, phi, level, physics, op, geo, solution=(phi_in, flux))
        return phi, est.tau_n, est.tau_t

    def discharged(_):
        zero = jnp.zeros_like(phi_hat)
        return zero, zero, zero

    field_free = (level == 0.0) & (jnp.max(jnp.abs(phi_hat)) == 0.0)
    phi_new, tau_n, tau_t = jax.lax.cond(field_free, discharged, charge, None)
    fe_r, fe_z = electric.traction(tau_n, tau_t, geo)

    # 3. tension-constrained Stokes with linearly implicit bending
    mob = stokes.mobility(frozen, physics, rule, unit_viscosity_ratio, layers.stokes_single, mirror=numerics.mirror)
    f_bend = jnp.concatenate(membrane.bending_force(frozen, physics.chi))
    jac = jax.jacfwd(membrane.membrane_force_flat)(x_star, physics.chi, state.zeta)
    force = f_bend + jac @ (x_hat / gamma - x_star) + physics.beta * jnp.concatenate([fe_r, fe_z])
    tension_op = membrane.tension_matrix(geo)
    div = membrane.divergence_matrix(geo)
    system = jnp.block([
        [jnp.eye(2 * n1) - (dt / gamma) * mob @ jac, -mob @ tension_op],
        [div, jnp.zeros((n1, n1))],
    ])
    rhs = jnp.concatenate([mob @ force, jnp.zeros(n1)])
    sol = jnp.linalg.solve(system, rhs)
    u, zeta = sol[: 2 * n1], sol[2 * n1:]
    x_new = (x_hat + dt * u) / gamma
    new_shape = Shape(x_new[:n1].at[0].set(0.0).at[-1].set(0.0), x_new[n1:])

    # 4. relabel to equal arclength (and optional spectral filter)
    phi_prev_new = state.phi
    old_shape = state.shape
    if numerics.reparametrize:
        def relabel(arrays):
            new_s, old_s, *scalars = arrays
            angles = equal_arclength_angles(new_s)
            return (evaluate_shape(new_s, angles), evaluate_shape(old_s, angles),
                    *(spectral.evaluate(f, angles, odd=False) for f in scalars))

        speed = geometry(new_shape).speed
        uneven = jnp.max(speed) / jnp.min(speed) - 1.0
        new_shape, old_shape, phi_new, phi_prev_new, zeta = jax.lax.cond(
            uneven > numerics.reparametrize_threshold, relabel, lambda arrays: arrays,
            (new_shape, old_shape, phi_new, phi_prev_new, zeta))
    if numerics.filter_strength > 0:
        new_shape = Shape(spectral.lowpass(new_shape.r, True, numerics.filter_strength),
                          spectral.lowpass(new_shape.z, False, numerics.filter_strength))

    if numerics.mirror:  # remove the round-off asymmetry of the solves (r, zeta even and z, phi_m odd about z = 0)
        new_shape = Shape(0.5 * (new_shape.r + new_shape.r[::-1]), 0.5 * (new_shape.z - new_shape.z[::-1]))
        phi_new, zeta = 0.5 * (phi_new - phi_new[::-1]), 0.5 * (zeta + zeta[::-1])

    a_new, v_new = area(new_shape), volume(new_shape)
    interior_r = new_shape.r[1:-1]
    status = jnp.where(
        ~(jnp.all(jnp.isfinite(x_new)) & jnp.all(jnp.isfinite(phi_new))), STATUS_NAN,
        jnp.where(jnp.abs(a_new / state.area0 - 1.0) > numerics.max_area_drift, STATUS_AREA,
                  jnp.where(jnp.abs(v_new / state.volume0 - 1.0) > numerics.max_volume_drift, STATUS_VOLUME,
                            jnp.where(jnp.any(interior_r <= 0.0), STATUS_CROSSING, STATUS_OK))))
    ok = (state.status == STATUS_OK) & (status == STATUS_OK) & (dt > 0)
    failed_now = (state.status == STATUS_OK) & (status != STATUS_OK) & (dt > 0)

    def keep(new, old):
        return jnp.where(ok, new, old)

    new_state = State(
        r=keep(new_shape.r, state.r), z=keep(new_shape.z, state.z), phi=keep(phi_new, state.phi),
        r_prev=keep(old_shape.r, state.r_prev), z_prev=keep(old_shape.z, state.z_prev),
        phi_prev=keep(phi_prev_new, state.phi_prev), zeta=keep(zeta, state.zeta), dt_prev=keep(jnp.asarray(dt, jnp.float64), state.dt_prev),
        level_prev=keep(jnp.asarray(level, jnp.float64), state.level_prev),
        t=keep(state.t + dt, state.t), area0=state.area0, volume0=state.volume0,
        status=jnp.where(failed_now, status, state.status).astype(jnp.int32),
        fail_time=jnp.where(failed_now, state.t + dt, state.fail_time))
    shape_out = new_state.shape
    height, diameter = extents(shape_out)  # once for both ratios (aspect_ratio, pole_to_pole_ratio)
    output = StepOutput(
        t=new_state.t, aspect_ratio=height / diameter, pole_ratio=(shape_out.z[0] - shape_out.z[-1]) / diameter,
        tmp_pole=new_state.phi[0], area=area(shape_out), volume=volume(shape_out),
        energy=bending_energy(shape_out), level=level, tension=keep(zeta, jnp.full_like(zeta, jnp.nan)),
        tau_n=keep(tau_n, jnp.full_like(zeta, jnp.nan)), tau_t=keep(tau_t, jnp.full_like(zeta, jnp.nan)))
    return new_state, output


SCALAR_FIELDS = ("t", "aspect_ratio", "pole_ratio", "tmp_pole", "area", "volume", "energy", "level")


def _frame_scan(state, dts, levels, physics, numerics, rule, unit_viscosity_ratio, checkpoint=False):
    """Scan over frames (outer) of steps (inner): per-step scalars, per-frame fields.

    With checkpoint=True only the frame boundaries are stored for reverse mode
    (memory ~ frames + steps_per_frame instead of steps).
    """

    def inner(carry, x):
        return step(carry, x[0], x[1], physics, numerics, rule, unit_viscosity_ratio)

    def outer(carry, xs):
        carry, out = jax.lax.scan(inner, carry, xs)
        frame = dict(r=carry.r, z=carry.z, phi=carry.phi, t=carry.t,
                     tension=out.tension[-1], tau_n=out.tau_n[-1], tau_t=out.tau_t[-1])
        scalars = {k: getattr(out, k) for k in SCALAR_FIELDS}
        return carry, (scalars, frame)

    if checkpoint:
        outer = jax.checkpoint(outer)
    return jax.lax.scan(outer, state, (dts, levels))


run_frames = eqx.filter_jit(_frame_scan)


FRAME_FIELDS = ("r", "z", "phi", "t", "tension", "tau_n", "tau_t")


@eqx.filter_jit
def run_chunk(state, dts, levels, slots, buffer, physics, numerics, rule, unit_viscosity_ratio):
    """Scan over the steps of one chunk: per-step scalars, and the fields of the
    steps with slot >= 0 written into row ``slot`` of ``buffer`` (frames at any step)."""

    def body(carry, x):
        state, buffer = carry
        dt, level, slot = x
        state, out = step(state, dt, level, physics, numerics, rule, unit_viscosity_ratio)
        values = dict(r=state.r, z=state.z, phi=state.phi, t=state.t, tension=out.tension, tau_n=out.tau_n,
                      tau_t=out.tau_t)
        row = jnp.maximum(slot, 0)
        buffer = {k: buffer[k].at[row].set(jnp.where(slot >= 0, values[k], buffer[k][row])) for k in FRAME_FIELDS}
        scalars = {k: getattr(out, k) for k in SCALAR_FIELDS}
        return (state, buffer), scalars

    (state, buffer), scalars = jax.lax.scan(body, (state, buffer), (dts, levels, slots))
    return state, scalars, buffer


def trajectory(shape: Shape, physics, pulse, t_end, n_steps, numerics, *, steps_per_frame: int = 1,
               unit_viscosity_ratio: bool = True, checkpoint: bool = True):
    """Pure, jittable, vmappable and differentiable simulation (no Python-side checks).

    n_steps: static tuple of steps per pulse segment
    (``pulse.steps(t_end, numerics.dt, numerics.ramp())``); each segment is
    split in fixed proportions (graded steps after the switch, then equal
    steps), so results are smooth in the switch times. Returns (final State, (per-step scalars dict of arrays (frames,
    steps_per_frame), per-frame dict)). Steps past the end are padded with dt = 0
    no-ops. unit_viscosity_ratio (static) must be False unless lam == 1.
    """
    _, dts, levels = pulse.step_times(t_end, n_steps, numerics.ramp())
    total = int(sum(n_steps))
    frames = -(-total // steps_per_frame)
    pad = frames * steps_per_frame - total
    dts = jnp.concatenate([dts, jnp.zeros(pad)]).reshape(frames, steps_per_frame)
    levels = jnp.concatenate([levels, jnp.zeros(pad)]).reshape(frames, steps_per_frame)
    rule = quadrature.rule(numerics.n, numerics.nodes_per_panel, numerics.panel_order)
    return _frame_scan(initial_state(shape), dts, levels, physics, numerics, rule, unit_viscosity_ratio, checkpoint)


class SimulationError(RuntimeError):
    """A run went unstable; ``result`` holds everything computed up to the failure."""

    def __init__(self, message: str, result):
        super().__init__(message)
        self.result = result


def frame_steps(step_ends: np.ndarray, save_every: float) -> np.ndarray:
    """Indices of the steps whose end is nearest to each multiple of save_every (and the last step)."""
    targets = save_every * np.arange(1, int(np.floor(step_ends[-1] / save_every * (1 + 1e-12))) + 1)
    idx = np.abs(step_ends[None, :] - targets[:, None]).argmin(axis=1) if targets.size else np.zeros(0, int)
    return np.unique(np.concatenate([idx, [step_ends.size - 1]]))


def simulate(shape, physics, pulse, t_end, numerics=None, save_every=None, *, throw=True,
             progress=None, frames_per_chunk=25, on_chunk=None):
    """Simulate the electrohydrodynamics of a vesicle from ``shape`` until ``t_end``.

    Arguments:
        shape: initial Shape (resampled to numerics.n if needed), or None for the
            stress-free prolate shape at physics.nu.
        physics: jaxves.Physics; pulse: a jaxves.pulses.Pulse; t_end: end time.
        numerics: jaxves.Numerics (n, dt, scheme, ...); defaults if None.
        save_every: simulated time between saved frames (default t_end/200, at
            least one step).
        throw: raise SimulationError (carrying the partial Result) if the run goes
            unstable; otherwise return the partial Result with status != 0.
        progress: callable(t_done, t_end) called between chunks, or True for a
            text progress bar on stderr.
        on_chunk: callable(partial_result) called after every chunk (for
            incremental saving).
    Returns: diagnostics.Result.
    Raises: ValueError for bad input (before any compile); SimulationError.
    """
    import sys
    import time as _time

    from . import diagnostics
    from ._checks import check_range, require_x64
    from .config import Numerics, Physics
    from .geometry import with_resolution

    require_x64()
    numerics = Numerics() if numerics is None else numerics
    if not isinstance(numerics, Numerics):
        raise TypeError("numerics must be a jaxves.Numerics")
    if not isinstance(physics, Physics):
        raise TypeError("physics must be a jaxves.Physics")
    check_range("t_end", t_end, 0.0, 1e6, low_open=True)
    if shape is None:
        from .shapes import stress_free_shape

        shape = stress_free_shape(float(physics.nu), "prolate", n=max(numerics.n, 32))
    if not isinstance(shape, Shape):
        raise TypeError("shape must be a jaxves.Shape (e.g. jaxves.stress_free_shape(nu))")
    shape = with_resolution(shape, numerics.n)
    numerics = resolve_symmetry(shape, numerics)
    rule = quadrature.rule(numerics.n, numerics.nodes_per_panel, numerics.panel_order)
    e0 = pulse.amplitude(0.0)
    # array leaves, so that a new beta or chi reuses the compiled program
    physics = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.float64), physics)
    state, init_scalars, init_frame, nu_shape = _start(shape, physics, jnp.asarray(e0, dtype=jnp.float64), rule)
    nu_shape = float(nu_shape)
    if abs(nu_shape - float(physics.nu)) > 1e-3:
        import warnings

        warnings.warn(f"the initial shape has reduced volume {nu_shape:.4f}, physics.nu = {float(physics.nu):.4f}")
    t_end = float(t_end)
    n_steps = pulse.steps(t_end, numerics.dt, numerics.ramp())
    _, dts, levels = pulse.step_times(t_end, n_steps, numerics.ramp())
    total = int(sum(n_steps))
    save_every = t_end / 200 if save_every is None else float(save_every)
    check_range("save_every", save_every, 0.0, low_open=True)
    dts, levels = np.asarray(dts), np.asarray(levels)
    # frames at the steps ending nearest to k * save_every; chunks of whole frames
    frame_idx = frame_steps(np.cumsum(dts), save_every)
    frames = frame_idx.size
    chunk_frames = [frame_idx[i:i + frames_per_chunk] for i in range(0, frames, frames_per_chunk)]
    chunk_ends = [int(c[-1]) + 1 for c in chunk_frames]
    chunk_starts = [0] + chunk_ends[:-1]
    chunk_len = max(e - b for b, e in zip(chunk_starts, chunk_ends))
    chunks = len(chunk_frames)
    slot_of_step = np.full(total, -1, dtype=np.int32)
    for c, idx in enumerate(chunk_frames):
        slot_of_step[idx] = np.arange(idx.size)

    def chunk_inputs(c):
        """Steps of chunk c, padded with dt = 0 no-ops to one static length (one compile)."""
        b, e = chunk_starts[c], chunk_ends[c]
        pad = chunk_len - (e - b)
        return (jnp.asarray(np.concatenate([dts[b:e], np.zeros(pad)])),
                jnp.asarray(np.concatenate([levels[b:e], np.zeros(pad)])),
                jnp.asarray(np.concatenate([slot_of_step[b:e], np.full(pad, -1, np.int32)])))

    unit = physics.is_unit_viscosity_ratio()
    scalars, frames_out = [jax.tree.map(lambda x: np.asarray(x)[None], init_scalars)], [
        jax.tree.map(lambda x: np.asarray(x)[None], init_frame)]

    def assemble(status, fail_time, steps_done):
        s = {k: np.concatenate([np.ravel(c[k]) for c in scalars])[: steps_done + 1] for k in init_scalars}
        f = {k: np.concatenate([c[k] for c in frames_out]) for k in init_frame}
        n_frames = 1 + int(np.searchsorted(frame_idx, steps_done, side="left"))
        f = {k: v[:n_frames] for k, v in f.items()}
        message = "ok" if status == STATUS_OK else f"stopped at t = {fail_time:.6g}: {STATUS_MESSAGES[status]}"
        return diagnostics.Result(
            t=s["t"], aspect_ratio=s["aspect_ratio"], pole_ratio=s["pole_ratio"], tmp_pole=s["tmp_pole"],
            area=s["area"], volume=s["volume"], energy=s["energy"], level=s["level"],
            frame_t=f["t"], shapes=np.stack([f["r"], f["z"]], axis=1), tmp=f["phi"], tension=f["tension"],
            tau_n=f["tau_n"], tau_t=f["tau_t"], status=int(status), fail_time=float(fail_time), message=message,
            metadata=dict(pulse=pulse.describe(), t_end=t_end, n=numerics.n, dt=numerics.dt, scheme=numerics.scheme,
                          symmetry=numerics.symmetry, steps=total))

    started = _time.time()
    steps_done = 0
    status = STATUS_OK
    buffer = {k: jnp.zeros((frames_per_chunk,) + np.shape(init_frame[k]), jnp.float64) for k in init_frame}
    for c in range(chunks):
        chunk_dts, chunk_levels, chunk_slots = chunk_inputs(c)
        state, sc, fr = run_chunk(state, chunk_dts, chunk_levels, chunk_slots, buffer, physics, numerics, rule, unit)
        real = chunk_ends[c] - chunk_starts[c]
        scalars.append({k: np.asarray(v)[:real] for k, v in sc.items()})
        frames_out.append({k: np.asarray(v)[: chunk_frames[c].size] for k, v in fr.items()})
        steps_done = chunk_ends[c]
        status = int(state.status)
        if progress is True:
            done = float(state.t)
            elapsed = _time.time() - started
            eta = elapsed * (t_end - done) / max(done, 1e-12)
            bar = "#" * int(30 * done / t_end)
            print(f"\r[{bar:<30}] t = {done:8.3f} / {t_end:g}  elapsed {elapsed:6.1f} s  ETA {eta:6.1f} s",
                  end="", file=sys.stderr, flush=True)
        elif callable(progress):
            progress(float(state.t), t_end)
        if on_chunk is not None:
            on_chunk(assemble(status, float(state.fail_time), _steps_valid(scalars, steps_done)))
        if status != STATUS_OK:
            break
    if progress is True:
        print(file=sys.stderr)
    result = assemble(status, float(state.fail_time), _steps_valid(scalars, steps_done))
    if status != STATUS_OK and throw:
        raise SimulationError(result.message, result)
    if status != STATUS_OK:
        import warnings

        warnings.warn(result.message)
    return result


@jax.jit
def _start(shape, physics, level, rule):
    """Initial state, the t = 0 scalars and frame of a Result, and the reduced volume, as one
    compiled program (eager calls compile every operation on its own: ~3 s per fresh process)."""
    state = initial_state(shape)
    est0 = electric._solve_jit(shape, state.phi, level, physics, rule)
    scalars = dict(t=state.t, aspect_ratio=aspect_ratio(shape), pole_ratio=pole_to_pole_ratio(shape),
                   tmp_pole=state.phi[0], area=state.area0, volume=state.volume0,
                   energy=bending_energy(shape), level=level)
    frame = dict(r=shape.r, z=shape.z, phi=state.phi, t=state.t, tension=jnp.full_like(shape.r, jnp.nan),
                 tau_n=est0.tau_n, tau_t=est0.tau_t)
    return state, scalars, frame, reduced_volume(shape)


def _steps_valid(scalars, steps_done):
    """Number of steps whose time advanced (a failed run freezes its time)."""
    t = np.concatenate([np.ravel(c["t"]) for c in scalars])[: steps_done + 1]
    moving = np.nonzero(np.diff(t) > 0)[0]
    return int(moving[-1] + 1) if moving.size else 0
