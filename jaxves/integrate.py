"""Semi-implicit time stepping of the coupled charging and shape evolution.

One step from t^n to t^{n+1} = t^n + dt (variable-step SBDF2; SBDF1 when
omega = 0, since BDF2 across a kink of X(t) loses an order), omega = dt / dt_prev:

    gamma = (1 + 2 omega)/(1 + omega),  X^ = (1 + omega) X^n - omega^2/(1 + omega) X^{n-1},
    X* = (1 + omega) X^n - omega X^{n-1}   (extrapolated, frozen geometry).

The step restarts with SBDF1 (omega = 0) at the first step and at the first step of
every pulse segment (where the field jumps); a smoothly varying field (a ramp, an AC
or decaying waveform) keeps SBDF2. The field amplitude of a step is its value at the
step end, e(t^{n+1}) (implicit in time, as the charging).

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
   On the mirror path (numerics.symmetry) this system is solved for the
   solutions symmetric about the equator only (3 n/2 + 2 unknowns, ``_mirror_fold``).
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

import dataclasses
import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import electric, membrane, outputs, quadrature, spectral, stokes
from .config import Numerics, Physics
from .geometry import Shape, area, equal_arclength_angles, geometry, is_symmetric, volume

#: Newton iterations of the charging coupled with the pores (``Stepper._porating_charge``)
PORATION_NEWTON = 4

STATUS_OK = 0
STATUS_NAN = 1
STATUS_AREA = 2
STATUS_VOLUME = 3
STATUS_CROSSING = 4
STATUS_STEPS = 5
STATUS_RESOLUTION = 6
STATUS_COLLAPSE = 7
#: curvature x node spacing above which a drift stop is a spatial one (STATUS_RESOLUTION): measured at the
#: stops of runs that finer steps rescue 0.35-0.66, of runs that they do not 0.93-1.82 (benchmarks/results/
#: stops.md, from the cases of random_box.md, pole_collapse.md and reversal_steps.md; tests/test_stops.py)
RESOLUTION_LIMIT = 0.8
#: the largest curvature x node spacing over a completed run above which its results are under-resolved
#: (``sharpened``): at the phase maps' resolution the runs that pass the converged pole collapse peak at
#: 1.00-1.21 and every BP run whose result differs from n = 32 (its sequence, or > 2 % in the final aspect
#: ratio) above 0.9, while the unflagged ones stay within 1.54 % (peaks up to 0.894); the seed presets at
#: the default Numerics peak at 0.24-0.54 (benchmarks/results/sharpening.md)
SHARPENED_LIMIT = 0.9
STATUS_MESSAGES = {
    STATUS_OK: "ok",
    STATUS_NAN: "non-finite values (numerical blow-up): reduce dt or increase n",
    STATUS_AREA: ("area drift above numerics.max_area_drift: reduce dt (the usual cause: a time-step error in "
                  "fast dynamics, strong fields or the first time unit after a switch), or increase n"),
    STATUS_VOLUME: ("volume drift above numerics.max_volume_drift: reduce dt (the usual cause: a time-step error "
                    "in fast dynamics, strong fields or the first time unit after a switch), or increase n"),
    STATUS_CROSSING: "the generating curve crossed the symmetry axis (self-intersection): increase n or reduce dt",
    STATUS_RESOLUTION: ("area or volume drift above the guard where the shape has sharpened to a curvature radius "
                        "of about one node spacing (curvature x spacing > integrate.RESOLUTION_LIMIT): a spatial "
                        "limit (a tip, or the rim of a polar dimple, sharpening), which a shorter dt does not lift: "
                        "increase n; where a finer run stops at about the same time, the model's shape itself "
                        "becomes singular there and no resolution passes it"),
    STATUS_COLLAPSE: ("the error-controlled step fell below adaptive.MIN_STEP x the largest step and still fails: the "
                      "dynamics become singular here, which no shorter step passes; where a larger n stops at the "
                      "same time the model itself breaks down there (benchmarks/results/stops.md: the pole collapse), "
                      "else increase n"),
    STATUS_STEPS: ("the error-controlled steps used numerics.max_steps attempts before t_end: raise max_steps, "
                   "or loosen numerics.rtol / atol"),
}


def sharpened(peak_resolution):
    """Whether a run's shape sharpened to about one node spacing (State.peak_resolution above
    SHARPENED_LIMIT): its results from then on are under-resolved even where it completed.
    Elementwise on an array of peaks (sweep members)."""
    return np.asarray(peak_resolution) > SHARPENED_LIMIT


def sharpened_warning(peak_resolution, peak_time) -> str:
    """'' or the warning of a run whose shape sharpened (``sharpened``)."""
    if not bool(sharpened(peak_resolution)):
        return ""
    return (f"the shape sharpened to a curvature radius of {1.0 / float(peak_resolution):.2g} node spacings at t = "
            f"{float(peak_time):.6g} (curvature x spacing above integrate.SHARPENED_LIMIT = {SHARPENED_LIMIT}): "
            "the results from then on are under-resolved (a polar dimple's rim or a tip); rerun with a larger n "
            "(sweeps: jaxves.sweep.refine_stops reruns such members)")


class State(eqx.Module):
    """Integrator state: current and previous shapes and potentials, current tension (arrays (n+1,))."""

    r: jax.Array
    z: jax.Array
    phi: jax.Array
    r_prev: jax.Array
    z_prev: jax.Array
    phi_prev: jax.Array
    zeta: jax.Array
    log_pores: jax.Array  # ln(N / N0) of jaxves.poration (0 without poration)
    log_pores_prev: jax.Array
    dt_prev: jax.Array
    t: jax.Array
    area0: jax.Array
    volume0: jax.Array
    status: jax.Array
    fail_time: jax.Array
    peak_resolution: jax.Array  # max over the accepted steps of ``resolution`` (shape sharpness)
    peak_time: jax.Array  # end time of the step where it peaked

    @property
    def shape(self) -> Shape:
        return Shape(self.r, self.z)


def initial_state(shape: Shape, phi=None) -> State:
    """State at t = 0 (phi_m = 0 unless given); strongly typed so that chunks reuse one compile."""
    f64 = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    phi = jnp.zeros_like(shape.r) if phi is None else f64(phi)
    return State(
        r=shape.r, z=shape.z, phi=phi, r_prev=shape.r, z_prev=shape.z, phi_prev=phi, zeta=jnp.zeros_like(shape.r),
        log_pores=jnp.zeros_like(shape.r), log_pores_prev=jnp.zeros_like(shape.r),
        dt_prev=f64(jnp.inf), t=f64(0.0), area0=f64(area(shape)), volume0=f64(volume(shape)),
        status=jnp.asarray(STATUS_OK, dtype=jnp.int32), fail_time=f64(jnp.nan),
        peak_resolution=f64(resolution(shape)), peak_time=f64(0.0))


def resolve_symmetry(shapes, numerics):
    """Numerics with symmetry 'auto' replaced by 'mirror' when every initial shape is
    symmetric about z = 0 (to 1e-10), else 'none'; rejects 'mirror' for an asymmetric shape."""
    shapes = [shapes] if isinstance(shapes, Shape) else list(shapes)
    if numerics.symmetry == "none":
        return numerics
    symmetric = all(is_symmetric(s) for s in shapes)
    if numerics.symmetry == "mirror" and not symmetric:
        raise ValueError("numerics.symmetry = 'mirror' needs initial shapes symmetric about z = 0 "
                         "(r(pi - alpha) = r(alpha), z(pi - alpha) = -z(alpha)); use 'auto' or 'none'")
    return dataclasses.replace(numerics, symmetry="mirror" if symmetric else "none")



class StepFields(eqx.Module):
    """What one step hands to the output machinery.

    fields: (len(outputs.NODES), n+1) r, z, tmp, tension, tau_n, tau_t, log_pores at the end of the step,
    on the labels of the new state; angles: the parameter values (on the labels the step
    started from) of the new nodes, where the step relabelled them (``relabel_fields``
    carries any field along); relabelled, advanced: whether the step relabelled the nodes,
    and whether it advanced at all (dt > 0, no failure).
    """

    fields: jax.Array
    angles: jax.Array
    relabelled: jax.Array
    advanced: jax.Array


def relabel_fields(fields, angles):
    """Fields (..., k, n+1) with rows r, z, then scalar fields even about the poles, evaluated at the
    parameter values ``angles`` (n+1,) by spectral interpolation (r odd and 0 on the axis, every other
    row even), all rows at once."""
    r = spectral.evaluate(fields[..., 0, :], angles, odd=True).at[..., 0].set(0.0).at[..., -1].set(0.0)
    return jnp.concatenate([r[..., None, :], spectral.evaluate(fields[..., 1:, :], angles, odd=False)], axis=-2)


class Stepper(eqx.Module):
    """One semi-implicit step (module docstring) for fixed physics, numerics and quadrature rule.

    Build it with ``make_step``; ``stepper(state, dt, level) -> (State, StepFields)``.
    The double layer of the Stokes operator is skipped only when lam == 1 is known
    concretely (``Physics.is_unit_viscosity_ratio``); a traced lam (jit, vmap or grad
    over lam) always gets the general path, so no run can drop the double layer at lam != 1.
    """

    physics: Physics
    rule: quadrature.Rule
    omega: jax.Array | None
    numerics: Numerics = eqx.field(static=True)
    unit_viscosity_ratio: bool = eqx.field(static=True)

    def __call__(self, state: State, dt, level, restart=False):
        """One step of length dt at field amplitude ``level`` (at the step end); ``restart``: take an
        SBDF1 step (the plan sets it on the first step of every pulse segment, where the field jumps)."""
        numerics, rule = self.numerics, self.rule
        n1 = state.r.shape[-1]
        omega = dt / state.dt_prev if numerics.scheme == "sbdf2" else jnp.asarray(0.0)
        # restart with SBDF1 where the field jumps: BDF2 across a kink in X(t) is only first order
        omega = jnp.where(jnp.isfinite(omega) & ~jnp.asarray(restart), omega, 0.0)
        gamma = (1.0 + 2.0 * omega) / (1.0 + omega)
        c_now, c_prev = 1.0 + omega, omega**2 / (1.0 + omega)

        x_now = jnp.concatenate([state.r, state.z])
        x_prev = jnp.concatenate([state.r_prev, state.z_prev])
        x_hat = c_now * x_now - c_prev * x_prev
        x_star = (1.0 + omega) * x_now - omega * x_prev
        phi_hat = c_now * state.phi - c_prev * state.phi_prev
        pores_hat = (c_now * jnp.exp(state.log_pores) - c_prev * jnp.exp(state.log_pores_prev)
                     if self.physics.poration is not None else None)
        frozen = Shape(x_star[:n1], x_star[n1:])
        geo = geometry(frozen)
        sharpness = _resolution(geo, n1)
        layers = quadrature.layer_operators(rule, frozen, mirror=numerics.mirror)
        if numerics.field_model == "averaged":
            phi_new, tau_n, tau_t = self._averaged(frozen, geo, layers, level)
            log_pores = jnp.zeros_like(phi_new)
        else:
            phi_new, tau_n, tau_t, log_pores = self._charge(frozen, geo, layers, phi_hat, pores_hat, level, gamma, dt)
        x_new, zeta = self._move(frozen, geo, layers, x_star, x_hat, state.zeta, tau_n, tau_t, gamma, dt)
        new_shape = Shape(x_new[:n1].at[0].set(0.0).at[-1].set(0.0), x_new[n1:])
        fields = jnp.stack([new_shape.r, new_shape.z, phi_new, zeta, tau_n, tau_t, log_pores])
        after, prev, angles, relabelled = self._relabel(
            fields, jnp.stack([state.r, state.z, state.phi, state.log_pores]))
        if numerics.filter_strength > 0:
            after = after.at[0].set(spectral.lowpass(after[0], True, numerics.filter_strength))
            after = after.at[1].set(spectral.lowpass(after[1], False, numerics.filter_strength))
        if numerics.mirror:
            after = _symmetrised(after)
        new_shape = Shape(after[0], after[1])

        status = self._status(state, new_shape, after)
        ok = (state.status == STATUS_OK) & (status == STATUS_OK) & (dt > 0)
        failed_now = (state.status == STATUS_OK) & (status != STATUS_OK) & (dt > 0)

        sharper = ok & (sharpness > state.peak_resolution)

        def keep(new, old):
            return jnp.where(ok, new, old)

        new_state = State(
            r=keep(new_shape.r, state.r), z=keep(new_shape.z, state.z), phi=keep(after[2], state.phi),
            r_prev=keep(prev[0], state.r_prev), z_prev=keep(prev[1], state.z_prev),
            phi_prev=keep(prev[2], state.phi_prev), zeta=keep(after[3], state.zeta),
            log_pores=keep(after[outputs.LOG_PORES_ROW], state.log_pores), log_pores_prev=keep(prev[3], state.log_pores_prev),
            dt_prev=keep(jnp.asarray(dt, jnp.float64), state.dt_prev),
            t=keep(state.t + dt, state.t), area0=state.area0, volume0=state.volume0,
            status=jnp.where(failed_now, status, state.status).astype(jnp.int32),
            fail_time=jnp.where(failed_now, state.t + dt, state.fail_time),
            peak_resolution=jnp.where(sharper, sharpness, state.peak_resolution),
            peak_time=jnp.where(sharper, state.t + dt, state.peak_time))
        return new_state, StepFields(fields=after, angles=angles, relabelled=relabelled & ok, advanced=ok)

    def _charge(self, frozen, geo, layers, phi_hat, pores_hat, level, gamma, dt):
        """Steps 1-2: implicit charging and the Maxwell tractions on the frozen shape, and ln(N/N0)
        (physics.poration). Either the field is off and the membrane discharged (phi_m stays 0, no
        electric stress, the pores reseal), or the membrane charges: at its resting conductance, and
        with poration coupled to the pores (``_porating_charge``)."""
        physics, rule, poration = self.physics, self.rule, self.physics.poration

        def charging(_):
            op = electric.operator(frozen, physics, rule, geo, layers)
            resting = op.implicit_charge(phi_hat, level, gamma, dt, physics.conductance)
            phi, phi_in, flux = resting if poration is None else self._porating_charge(
                op, resting, phi_hat, pores_hat, level, gamma, dt)
            est = electric.fields(frozen, phi, level, physics, op, geo, solution=(phi_in, flux))
            return phi, est.tau_n, est.tau_t, self._log_pores(pores_hat, phi, gamma, dt)

        def discharged(_):
            zero = jnp.zeros_like(phi_hat)
            return zero, zero, zero, self._log_pores(pores_hat, zero, gamma, dt)

        field_free = (level == 0.0) & (jnp.max(jnp.abs(phi_hat)) == 0.0)
        return jax.lax.cond(field_free, discharged, charging, None)

    def _log_pores(self, pores_hat, phi, gamma, dt):
        """ln(N/N0) after the step at TMP phi (zeros without poration)."""
        poration = self.physics.poration
        return jnp.zeros_like(phi) if poration is None else jnp.log(poration.implicit_density(pores_hat, gamma, dt, phi))

    def _porating_charge(self, op, resting, phi_hat, pores_hat, level, gamma, dt):
        """(phi_m, phi_i, q) of the charging coupled with the pore density N (``jaxves.poration``):
        gamma phi - phi_hat = dt (E_n,out(phi) - g(N(phi)) phi), N(phi) the BDF pore update at TMP phi.
        PORATION_NEWTON Newton iterations on phi from the solve at the resting conductance ``resting``
        (the pores' conductance linearised node by node: g + phi dg/dphi on the diagonal), taken only
        where the pores would conduct more than poration.COUPLING_FLOOR after the resting step (else
        the resting solve stands: the program without poration, to round-off; the cost of poration
        below threshold: benchmarks/poration.py, section 3)."""
        poration, g_rest = self.physics.poration, self.physics.conductance
        coupled = poration.is_coupled(poration.implicit_density(pores_hat, gamma, dt, resting[0]))

        def newton(solution):
            phi = solution[0]
            n_new, slope = jax.jvp(lambda v: poration.implicit_density(pores_hat, gamma, dt, v), (phi,),
                                   (jnp.ones_like(phi),))
            dg = poration.pore_conductance * slope
            return op.implicit_charge(phi_hat + dt * dg * phi**2, level, gamma, dt,
                                      g_rest + poration.conductance(n_new) + dg * phi)

        def iterate(solution):
            return jax.lax.fori_loop(0, PORATION_NEWTON, lambda _, s: newton(s), solution)

        return jax.lax.cond(coupled, iterate, lambda s: s, resting)

    def _averaged(self, frozen, geo, layers, level):
        """Steps 1-2 of the period-averaged model (numerics.field_model = 'averaged'): the
        steady-periodic TMP phasor Phi of the field level * sin(omega t) on the frozen shape and the
        period-averaged tractions; phi_m holds the TMP amplitude in phase with the north pole,
        Re(Phi conj(Phi_pole)) / |Phi_pole| (odd about the equator, like phi_m)."""
        physics = self.physics

        def averaged(_):
            op = electric.operator(frozen, physics, self.rule, geo, layers)
            phasor, phi_in, flux = op.periodic_charge(level, self.omega, physics.conductance)
            tau_n, tau_t = electric.averaged_tractions(phasor, (phi_in, flux), physics, geo)
            pole = phasor[0] / jnp.sqrt(jnp.real(phasor[0] * jnp.conj(phasor[0])) + 1e-300)
            return jnp.real(phasor * jnp.conj(pole)), tau_n, tau_t

        def off(_):
            zero = jnp.zeros_like(frozen.r)
            return zero, zero, zero

        return jax.lax.cond(level == 0.0, off, averaged, None)

    def _move(self, frozen, geo, layers, x_star, x_hat, zeta_prev, tau_n, tau_t, gamma, dt):
        """Step 3: tension-constrained Stokes with linearly implicit bending; returns (X^{n+1}, zeta)."""
        physics, numerics = self.physics, self.numerics
        n1 = frozen.r.shape[-1]
        fe_r, fe_z = electric.traction(tau_n, tau_t, geo)
        mob = stokes.mobility(frozen, physics, self.rule, self.unit_viscosity_ratio, layers.stokes_single,
                              mirror=numerics.mirror)
        # [[I - (dt/gamma) M J, -M T], [Div, 0]] [u; zeta] = [M force; 0]; on the mirror path restricted to
        # solutions symmetric about the equator, u = S_u v, zeta = S_t w, on the rows of the upper half,
        # with the Jacobian J needed only along the columns of S_u (forward mode, one JVP per column);
        # R S_u = I, so the identity block stays an identity
        fold = _mirror_fold(n1) if numerics.mirror else None
        rows_u = slice(None) if fold is None else fold.velocity_rows
        rows_t = slice(None) if fold is None else fold.tension_rows
        tangents = jnp.eye(2 * n1) if fold is None else jnp.asarray(fold.velocity)
        f_bend = jnp.concatenate(membrane.bending_force(frozen, physics.chi))
        jac = jax.vmap(lambda v: jax.jvp(lambda x: membrane.membrane_force_flat(x, physics.chi, zeta_prev),
                                         (x_star,), (v,))[1], in_axes=1, out_axes=1)(tangents)
        force = f_bend + jac @ (x_hat / gamma - x_star)[rows_u] + physics.beta * jnp.concatenate([fe_r, fe_z])
        tension_force = membrane.tension_matrix(geo)
        divergence = membrane.divergence_matrix(geo)[rows_t]
        if fold is not None:
            tension_force, divergence = tension_force @ fold.tension, divergence @ fold.velocity
        mob_rows = mob[rows_u]
        system = jnp.block([
            [jnp.eye(jac.shape[1]) - (dt / gamma) * mob_rows @ jac, -mob_rows @ tension_force],
            [divergence, jnp.zeros((divergence.shape[0], tension_force.shape[1]))],
        ])
        sol = jnp.linalg.solve(system, jnp.concatenate([mob_rows @ force, jnp.zeros(divergence.shape[0])]))
        velocity, tension = sol[: jac.shape[1]], sol[jac.shape[1]:]
        if fold is not None:
            velocity, tension = fold.velocity @ velocity, fold.tension @ tension
        return (x_hat + dt * velocity) / gamma, tension

    def _relabel(self, new, old):
        """Step 4: relabel every field of the new (6, n+1) and old (3, n+1: r, z, phi) states to
        equal arclength of the new shape when its spacing is uneven beyond the threshold.
        Returns (new, old, the angles of the new nodes, whether it relabelled)."""
        nodes = jnp.asarray(spectral.nodes(new.shape[-1] - 1))
        if not self.numerics.reparametrize:
            return new, old, nodes, jnp.asarray(False)

        def relabel(arrays):
            new, old, _ = arrays
            angles = equal_arclength_angles(Shape(new[0], new[1]))
            return relabel_fields(new, angles), relabel_fields(old, angles), angles

        speed = geometry(Shape(new[0], new[1])).speed
        uneven = jnp.max(speed) / jnp.min(speed) - 1.0 > self.numerics.reparametrize_threshold
        new, old, angles = jax.lax.cond(uneven, relabel, lambda arrays: arrays, (new, old, nodes))
        return new, old, angles, uneven

    def _status(self, state, new_shape, fields):
        """STATUS_* of the new state (NaN, area or volume drift, nodes crossing the axis); a drift where
        the curvature radius has fallen to about the node spacing is STATUS_RESOLUTION."""
        numerics = self.numerics
        a_new, v_new = area(new_shape), volume(new_shape)
        status = jnp.where(
            ~jnp.all(jnp.isfinite(fields[:3])), STATUS_NAN,
            jnp.where(jnp.abs(a_new / state.area0 - 1.0) > numerics.max_area_drift, STATUS_AREA,
                      jnp.where(jnp.abs(v_new / state.volume0 - 1.0) > numerics.max_volume_drift, STATUS_VOLUME,
                                jnp.where(jnp.any(new_shape.r[1:-1] <= 0.0), STATUS_CROSSING, STATUS_OK))))
        drifted = (status == STATUS_AREA) | (status == STATUS_VOLUME)
        # the curvature only where a drift stops the run (skipped outside vmap on every other step)
        spatial = jax.lax.cond(drifted, lambda s: resolution(s) > RESOLUTION_LIMIT, lambda s: jnp.asarray(False),
                               Shape(state.r, state.z))
        return jnp.where(spatial, STATUS_RESOLUTION, status)


def resolution(shape: Shape):
    """max over the nodes of max(|k1|, |k2|) ds, ds = |dX/dalpha| pi / n the node spacing: about 1 where
    the curvature radius is one node spacing."""
    return _resolution(geometry(shape), shape.r.shape[-1])


def _resolution(geo, n1: int):
    """``resolution`` from the shape's geometry (n1 = n + 1 nodes). The step takes it on the extrapolated
    shape at which it evaluates its operators (State.peak_resolution: the running maximum)."""
    spacing = geo.speed * jnp.pi / (n1 - 1)
    return jnp.max(jnp.maximum(jnp.abs(geo.k1), jnp.abs(geo.k2)) * spacing)


#: the state rows of the step's fields (r, z, phi_m, tension, ln N/N0) and their parity under the
#: mirror z -> -z (alpha -> pi - alpha)
_MIRROR_ROWS = np.array([0, 1, 2, 3, outputs.LOG_PORES_ROW])
_MIRROR_PARITY = np.array([1.0, -1.0, -1.0, 1.0, 1.0])[:, None]


class _MirrorFold(NamedTuple):
    """Symmetric fields as S y: the bases S (numpy) and the rows of y's nodes (see ``_mirror_fold``)."""

    velocity_rows: np.ndarray
    velocity: np.ndarray  # (2(n+1), n + 1): [u_r; u_z] from u_r at i <= n/2 and u_z at i < n/2
    tension_rows: np.ndarray
    tension: np.ndarray  # (n+1, n/2 + 1)


@functools.lru_cache(maxsize=None)
def _mirror_fold(n1: int) -> _MirrorFold:
    """The bases S and rows R of the velocity (r, z) and the tension for fields symmetric about the equator.

    A symmetric field (u_r and zeta even, u_z odd under alpha -> pi - alpha) is S y with y its
    values on the upper half (i <= n/2; u_z without the equator node, where it vanishes). The
    step's operators commute with the mirror, so R A S y = R b (R: the rows of y's nodes) has the
    symmetric solution of A x = b: a system of 3 n/2 + 2 unknowns instead of 3 (n + 1).
    """
    n = n1 - 1
    half = n // 2

    def fold(count, parity):
        s = np.zeros((n1, count))
        for j in range(count):
            s[n - j, j] = parity
            s[j, j] = 1.0  # the equator node (j = n - j) once
        return s

    even, odd = fold(half + 1, 1.0), fold(half, -1.0)
    velocity = np.block([[even, np.zeros((n1, half))], [np.zeros((n1, half + 1)), odd]])
    velocity_rows = np.concatenate([np.arange(half + 1), n1 + np.arange(half)])
    return _MirrorFold(velocity_rows, velocity, np.arange(half + 1), even)


def _symmetrised(fields):
    """Fields (..., 7, n+1) with the round-off asymmetry of the state rows removed (mirror path)."""
    state = fields[..., _MIRROR_ROWS, :]
    return fields.at[..., _MIRROR_ROWS, :].set(0.5 * (state + _MIRROR_PARITY * state[..., ::-1]))


def relabelled_history(stepper, fields, angles):
    """Earlier step ends (..., 7, n+1) carried to the labels of a relabelling step (mirror path: symmetrised,
    so that saved values keep the exact symmetry of the state)."""
    fields = relabel_fields(fields, angles)
    return _symmetrised(fields) if stepper.numerics.mirror else fields


def make_step(physics: Physics, numerics: Numerics, rule: quadrature.Rule | None = None, omega=None) -> Stepper:
    """The step of this physics and numerics (rule: the quadrature of numerics.n, built if None;
    omega: the angular frequency of the AC field of the averaged field model).

    numerics.symmetry 'auto' is read as 'none' here (resolve it first with ``resolve_symmetry``).
    """
    if rule is None:
        rule = quadrature.rule(numerics.n, numerics.nodes_per_panel, numerics.panel_order)
    # the fields that only plan the steps (dt, the graded steps after switches, the tolerances of
    # error-controlled steps: jaxves.adaptive.Limits carries them as arrays) are set to their
    # defaults in the step's static numerics, so that one compiled program serves every dt
    planning = {name: getattr(Numerics, name)
                for name in ("dt", "switch_start", "switch_window", "steps_per_scale", "field_tolerance", "rtol", "atol")}
    if physics.poration is not None and omega is not None:
        raise ValueError("poration needs the time-resolved field (numerics.field_model = 'resolved'): the pore "
                         "creation rate follows the instantaneous TMP, which the period-averaged model does not have")
    if (numerics.field_model == "averaged") != (omega is not None):
        raise ValueError("make_step: omega is the AC frequency of numerics.field_model = 'averaged' (and only of it)")
    model = "averaged" if omega is not None else "resolved"  # 'auto' resolved by jaxves.fieldmodel.resolve
    return Stepper(physics=physics, rule=rule, omega=omega,
                   numerics=dataclasses.replace(numerics, field_model=model, **planning),
                   unit_viscosity_ratio=physics.is_unit_viscosity_ratio())
