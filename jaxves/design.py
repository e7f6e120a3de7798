"""Differentiable pulse design: objectives of a simulation, their derivatives,
bounded (and constrained) gradient fits, and derivative-based root finding.

Workflow
--------
1. Fix what changes the compiled program in an :class:`Experiment` (initial
   shape, numerics, end time, static step counts per pulse segment, frames for
   checkpointing)::

       exp = design.experiment(physics, pulses.unipolar(5.25), t_end=30.0,
                               numerics=Numerics(n=16, dt=0.2))

2. Write the design parameters as a dict of floats and a ``build(params) ->
   (physics, pulse)`` that turns them into the simulation inputs; combine it
   with a *loss* of the :class:`Outcome` (the objective functions below:
   :func:`final_aspect_ratio`, :func:`aspect_ratio_error`,
   :func:`mode_distance`, :func:`peak_tmp`, :func:`tmp_integral`,
   :func:`field_energy`, :func:`peak_tmp_volts`, and with ``jaxves.Poration``
   :func:`peak_pore_fraction`, :func:`peak_pore_density`)::

       f = design.objective(exp, build, design.final_aspect_ratio,
                            metrics={"peak_volts": lambda o: design.peak_tmp_volts(o, setup)})

   ``f(params) -> (value, aux)`` is pure and jittable.
3. Differentiate it (:func:`value_and_grad`, forward or reverse mode), find a
   crossing (:func:`find_root`, safeguarded Newton on the exact derivative),
   or optimise it (:func:`fit`: optax on bound-transformed parameters, with
   inequality constraints by penalty or augmented Lagrangian).

Derivatives
-----------
Every segment of a pulse is integrated with ``dt = length / n_steps`` for a
static ``n_steps`` (``jaxves.solve``), so the outcome is a smooth
function of switch times, widths, levels and physical parameters. Two modes:

* ``mode="forward"`` (jacfwd): cost ~ p tangent passes for p scalar
  parameters (computed together, the primal once), memory independent of the
  number of steps (no tape). For the handful of parameters of pulse design it
  is the faster mode: at n = 16 (2-core CPU) a step costs ~1 ms, with one
  tangent ~4 ms, with two ~7.5 ms, and a reverse-mode step (checkpointed, so
  recomputed once) ~20-30 ms; forward mode also compiles 3-5x faster.
* ``mode="reverse"`` (value_and_grad): cost independent of p; with
  ``Experiment.checkpoint_every`` (default round(sqrt(steps))) the steps are
  ``jax.checkpoint``-ed in groups, so memory grows like groups + steps per group
  (~ 2 sqrt(steps)) instead of like the number of steps: the tape of one
  step is ~8 MiB at n = 16 (benchmarks/bench_gradient_memory.py).

Float64 must be enabled by the caller (``jax.config.update("jax_enable_x64", True)``).
"""
from __future__ import annotations

import math
import time
import weakref
from typing import Any, Callable, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import compilation
from ._checks import require_x64
from .config import Numerics, Physics
from .diagnostics import legendre_modes
from .geometry import Shape, aspect_ratio
from .shapes import initial_shape
from .solver import SaveAt, Solution, plan_steps, prepare, solve

__all__ = [
    "Experiment",
    "Outcome",
    "experiment",
    "final_aspect_ratio",
    "aspect_ratio_error",
    "legendre_target",
    "mode_distance",
    "peak_tmp",
    "max_tmp",
    "tmp_integral",
    "field_energy",
    "volts_per_tmp",
    "peak_tmp_volts",
    "objective",
    "value_and_grad",
    "fit",
    "FitResult",
    "find_root",
    "RootResult",
    "to_unbounded",
    "from_unbounded",
]


# ----------------------------------------------------------------------------
# the simulation as a pure function
# ----------------------------------------------------------------------------
class Outcome(eqx.Module):
    """Everything an objective may use from one simulation.

    solution: the jaxves.Solution of the run (per-step scalars in ``solution.steps``,
        node fields at the experiment's frame times in ``solution.frames``).
    dt: step sizes (steps,); physics, pulse: the inputs (their leaves may be tracers).
    """

    solution: Solution
    dt: jax.Array
    physics: Physics
    pulse: Any

    @property
    def state(self):
        """The final integrator State (``state.shape`` is the final Shape)."""
        return self.solution.state

    @property
    def scalars(self) -> dict:
        """Per-step time series {'t', aspect_ratio, pole_ratio, tmp_pole, ...: (steps,)}."""
        return self.solution.steps

    @property
    def frames(self) -> dict:
        """Node fields {r, z, tmp, tension, tau_n, tau_t, log_pores: (frames, n+1)} at the ends of Experiment.frame_steps."""
        return self.solution.frames

    @property
    def final_shape(self) -> Shape:
        return self.state.shape

    @property
    def status(self):
        """integrate.STATUS_* code (0 = ok)."""
        return self.solution.status

    @property
    def mask(self):
        """True on steps of positive length."""
        return self.dt > 0


class Experiment(eqx.Module):
    """The static part of a differentiable simulation.

    shape: initial Shape at numerics.n nodes; numerics: jaxves.Numerics;
    t_end: end time; n_steps: steps per pulse segment (static tuple, one entry
    per segment of the pulses it will run); frame_steps: indices of the steps at
    whose ends the node fields are saved (``Outcome.frames``: their times move
    with the steps, so objectives of the frames are smooth in the pulse times);
    checkpoint_every: steps per reverse-mode checkpoint (memory ~ steps /
    checkpoint_every + checkpoint_every).
    The viscosity ratio follows the physics (``jaxves.solve``): lam == 1 known
    concretely skips the double layer, a traced lam (a design parameter) never does.
    """

    shape: Shape
    numerics: Numerics
    t_end: float = eqx.field(static=True)
    n_steps: tuple = eqx.field(static=True)
    frame_steps: tuple = eqx.field(static=True, default=())
    checkpoint_every: int = eqx.field(static=True, default=1)

    @property
    def total_steps(self) -> int:
        return int(sum(self.n_steps))

    def step_sizes(self, pulse):
        """Step size of each segment for this pulse (checks that moved switch
        times keep dt reasonable): array (segments,)."""
        starts, ends, _ = pulse.segments(self.t_end)
        return (ends - starts) / jnp.maximum(jnp.asarray(self.n_steps, dtype=jnp.float64), 1.0)

    def run(self, physics: Physics, pulse) -> Outcome:
        """Simulate (pure, jittable, differentiable in physics and pulse leaves) through ``jaxves.solve``."""
        if pulse.n_segments != len(self.n_steps):
            raise ValueError(
                f"Experiment.run: the pulse has {pulse.n_segments} segments but the experiment was built "
                f"with n_steps for {len(self.n_steps)} ({self.n_steps}); build it from a pulse of the same kind"
            )
        _, dts, _ = pulse.step_times(self.t_end, self.n_steps, self.numerics.ramp())
        frame_ts = jnp.cumsum(dts)[jnp.asarray(self.frame_steps, dtype=int)]
        sol = solve(self.shape, physics, pulse, self.t_end, self.numerics,
                    SaveAt(frames=frame_ts, steps=True), n_steps=self.n_steps,
                    checkpoint_every=self.checkpoint_every)
        return Outcome(solution=sol, dt=dts, physics=physics, pulse=pulse)


def experiment(physics: Physics, pulse, t_end: float, numerics: Numerics | None = None, *,
               shape: Shape | None = None, branch: str = "prolate", n_steps: tuple | None = None,
               cover=(), checkpoint_every: int | None = None, frames: int | None = None) -> Experiment:
    """Build an :class:`Experiment` (concrete inputs; runs no simulation).

    Arguments:
        physics: template jaxves.Physics (its nu sets the default initial shape).
        pulse: template pulse (its kind fixes the number of segments).
        t_end: end time of every run.
        numerics: jaxves.Numerics (default Numerics(n=16, dt=0.1)).
        shape: initial shape (resampled to numerics.n); default
            ``initial_shape(physics.nu, numerics.n, branch=branch)``.
        n_steps: static steps per segment; default ``plan_steps(pulse, t_end, numerics, cover)``
            (give the extreme pulses of a design range in ``cover`` so that no
            segment's dt grows much beyond numerics.dt when switch times move).
        checkpoint_every: steps per reverse-mode checkpoint; default
            round(sqrt(total steps)), which minimises the memory.
        frames: number of frames (``Outcome.frames``) at the ends of equally spaced steps,
            the last one included; default round(sqrt(total steps)).
    Raises: ValueError for inconsistent inputs.
    """
    require_x64()
    numerics = Numerics(n=16, dt=0.1) if numerics is None else numerics
    numerics.require_fixed_steps("pulse design (reverse-mode gradients)")
    if not isinstance(physics, Physics):
        raise TypeError("physics must be a jaxves.Physics")
    t_end = float(t_end)
    if not math.isfinite(t_end) or t_end <= 0:
        raise ValueError(f"t_end must be a finite number > 0, got {t_end!r}")
    n_steps = plan_steps(pulse, t_end, numerics, cover) if n_steps is None else tuple(int(c) for c in n_steps)
    if len(n_steps) != pulse.n_segments or min(n_steps) < 0 or sum(n_steps) == 0:
        raise ValueError(f"n_steps = {n_steps} must have {pulse.n_segments} entries >= 0 with a positive sum")
    default = max(1, int(round(math.sqrt(sum(n_steps)))))
    checkpoint_every = default if checkpoint_every is None else int(checkpoint_every)
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    frames = default if frames is None else int(frames)
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    if shape is None:
        shape = initial_shape(float(physics.nu), numerics.n, branch=branch)
    shape, numerics = prepare(shape, numerics)
    total = sum(n_steps)
    frame_steps = tuple(sorted({int(round(k * total / frames)) - 1 for k in range(1, frames + 1)}))
    return Experiment(shape=shape, numerics=numerics, t_end=t_end, n_steps=n_steps, frame_steps=frame_steps,
                      checkpoint_every=checkpoint_every)


# ----------------------------------------------------------------------------
# objectives of an Outcome (all pure, differentiable)
# ----------------------------------------------------------------------------
def final_aspect_ratio(out: Outcome):
    """(max z - min z) / (2 max r) of the final shape (> 1 prolate, < 1 oblate)."""
    return aspect_ratio(out.state.shape)


def aspect_ratio_error(out: Outcome, target):
    """(final aspect ratio - target)^2."""
    return (final_aspect_ratio(out) - target) ** 2


def legendre_target(shape: Shape, lmax: int = 8):
    """Legendre amplitudes s_0..s_lmax of a target shape (diagnostics.legendre_modes)."""
    return legendre_modes(shape, lmax)


def mode_distance(out: Outcome, target, lmax: int | None = None):
    """Squared L2 distance sum_l (s_l - s_l,target)^2 of the Legendre amplitudes
    of the final shape, l = 0..lmax (s_0 = mean radius).

    target: a Shape, or an array of amplitudes (then lmax = len(target) - 1).
    """
    if isinstance(target, Shape):
        lmax = 8 if lmax is None else lmax
        target = legendre_modes(target, lmax)
    target = jnp.asarray(target)
    lmax = target.shape[0] - 1 if lmax is None else lmax
    modes = legendre_modes(out.state.shape, lmax)
    return jnp.sum((modes - target[: lmax + 1]) ** 2)


def _tmp_samples(out: Outcome, where: str):
    if where == "pole":
        return jnp.abs(out.scalars["tmp_pole"]), out.mask
    if where == "membrane":
        phi = jnp.abs(out.frames["tmp"])
        return phi.reshape(-1), jnp.ones(phi.size, dtype=bool)
    raise ValueError(f"where must be 'pole' or 'membrane', got {where!r}")


def peak_tmp(out: Outcome, temperature: float = 0.01, where: str = "pole"):
    """Smooth maximum of |TMP| (dimensionless, in units of E0 a).

    T logsumexp(|phi| / T) over the samples: every step's north-pole TMP
    (``where="pole"``, where an axial field charges the membrane most) or every
    node of every saved frame (``"membrane"``). It bounds the true maximum M
    from above: M <= value <= M + T log(samples), and in practice exceeds it
    by ~ T log(number of samples within ~T of the peak).
    """
    x, mask = _tmp_samples(out, where)
    return temperature * jax.nn.logsumexp(x / temperature, b=mask.astype(x.dtype))


def max_tmp(out: Outcome, where: str = "pole"):
    """Exact max |TMP| (not smooth; for reporting)."""
    x, mask = _tmp_samples(out, where)
    return jnp.max(jnp.where(mask, x, 0.0))


def tmp_integral(out: Outcome, power: int = 2):
    """int |TMP_pole|^power dt over the run (power 1 or 2)."""
    x = out.scalars["tmp_pole"]
    x = x**2 if power == 2 else jnp.abs(x) ** power
    return jnp.sum(x * out.dt)


def field_energy(out: Outcome):
    """Energy spent by the field, beta int e(t)^2 dt (dimensionless: the
    electric stress scale beta times the time the squared amplitude is on)."""
    return out.physics.beta * jnp.sum(out.scalars["level"] ** 2 * out.dt)


def peak_pore_fraction(out: Outcome, temperature: float = 1e-4):
    """Smooth maximum over the steps of the porated area fraction (``jaxves.poration``; 0 without
    pores): T logsumexp(fraction / T), within T log(steps) above the true maximum."""
    x = out.scalars["pore_fraction"]
    return temperature * jax.nn.logsumexp(x / temperature, b=out.mask.astype(x.dtype))


def peak_pore_density(out: Outcome, temperature: float = 0.1):
    """Smooth maximum of ln(N/N0) over the nodes of the saved frames (``Experiment.frame_steps``):
    T logsumexp(ln(N/N0) / T); in m^-2, N0 exp(value) with N0 = physics.poration.resting_density.
    With poration the field strength is the pulse level (the Poration's V_ep / (E0 a) is fixed by
    its setup), so design the amplitude through the pulse, not through physics.beta."""
    x = out.frames["log_pores"].reshape(-1)
    return temperature * jax.nn.logsumexp(x / temperature)


def volts_per_tmp(setup, beta=None):
    """Volts per unit dimensionless TMP, E0 a.

    With beta given (possibly traced) E0 is the field that gives this beta for
    the setup's other parameters (setup.field_for_beta), so that the volts
    follow a design that changes the field strength; otherwise setup.E0.
    """
    if beta is None:
        return setup.potential_scale
    return setup.a * setup.field_for_beta(beta)


def peak_tmp_volts(out: Outcome, setup, temperature: float = 0.01, where: str = "pole"):
    """Smooth peak |TMP| in volts for a units.DimensionalSetup, with E0 from the
    run's physics.beta (see volts_per_tmp)."""
    return volts_per_tmp(setup, out.physics.beta) * peak_tmp(out, temperature, where)


def objective(exp: Experiment, build: Callable, loss: Callable, metrics: Mapping[str, Callable] | None = None):
    """Objective of design parameters: ``f(params) -> (loss(outcome), aux)``.

    build(params) -> (physics, pulse); loss(outcome) -> scalar; metrics: dict
    name -> fn(outcome) of extra quantities returned in aux (always with
    'final_aspect_ratio', 'max_tmp' and 'status'). Pure and jittable.
    """
    metrics = dict(metrics or {})

    def f(params):
        physics, pulse = build(params)
        out = exp.run(physics, pulse)
        aux = {"final_aspect_ratio": final_aspect_ratio(out), "max_tmp": max_tmp(out), "status": out.status}
        aux.update({k: m(out) for k, m in metrics.items()})
        return loss(out), aux

    return f


# ----------------------------------------------------------------------------
# derivatives
# ----------------------------------------------------------------------------
MODES = ("forward", "reverse")


def value_and_grad(fun: Callable, *, mode: str = "forward", has_aux: bool = False, jit: bool = True,
                   compile: str = "optimised"):
    """(value[, aux]) and gradient of a scalar ``fun(params, *args)`` w.r.t. params.

    Returns g with g(params, *args) -> (value, grad) or ((value, aux), grad),
    like jax.value_and_grad. mode "forward" uses jacfwd (p tangents, no tape),
    "reverse" jax.value_and_grad (one backward pass; memory bounded by the
    Experiment's checkpointing). ``compile``: how the program is compiled (``jaxves.compilation.COMPILES``,
    as ``Numerics.compile`` without 'auto'): 'quick' for short runs whose compile dominates.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "reverse":
        g = jax.value_and_grad(fun, has_aux=has_aux)
    else:
        def wrapped(params, *args):
            out = fun(params, *args)
            value = out[0] if has_aux else out
            return value, out

        jac = jax.jacfwd(wrapped, has_aux=True)

        def g(params, *args):
            grad, out = jac(params, *args)
            return out, grad

    return compilation.array_jit(g, compile=compile) if jit else g


# ----------------------------------------------------------------------------
# bound transforms
# ----------------------------------------------------------------------------
def _kind(lo, hi) -> str:
    lo_f = lo is not None and math.isfinite(lo)
    hi_f = hi is not None and math.isfinite(hi)
    if lo_f and hi_f:
        if not hi > lo:
            raise ValueError(f"bounds: upper {hi} must exceed lower {lo}")
        return "both"
    return "lower" if lo_f else "upper" if hi_f else "free"


def _parse_bounds(params: Mapping, bounds: Mapping | None):
    if not isinstance(params, Mapping):
        raise TypeError("params must be a dict name -> float or array")
    bounds = dict(bounds or {})
    unknown = set(bounds) - set(params)
    if unknown:
        raise ValueError(f"bounds for unknown parameters {sorted(unknown)}; parameters: {sorted(params)}")
    out = {}
    for k in params:
        lo, hi = bounds.get(k, (None, None)) or (None, None)
        lo = None if lo is None else float(lo)
        hi = None if hi is None else float(hi)
        out[k] = (_kind(lo, hi), lo, hi)
    return out


def _inv_softplus(y):
    return y + jnp.log(-jnp.expm1(-y))


def to_unbounded(params: Mapping, bounds: Mapping | None):
    """Map bounded params to unconstrained u (logit / inverse softplus); the
    inverse of :func:`from_unbounded`. Values must lie strictly inside."""
    spec = _parse_bounds(params, bounds)
    u = {}
    for k, x in params.items():
        kind, lo, hi = spec[k]
        x = jnp.asarray(x, dtype=jnp.float64)
        xn = np.asarray(x)
        if kind in ("both", "lower") and np.any(xn <= lo) or kind in ("both", "upper") and np.any(xn >= hi):
            raise ValueError(f"initial {k} = {xn} must lie strictly inside its bounds ({lo}, {hi})")
        if kind == "both":
            y = (x - lo) / (hi - lo)
            u[k] = jnp.log(y) - jnp.log1p(-y)
        elif kind == "lower":
            u[k] = _inv_softplus(x - lo)
        elif kind == "upper":
            u[k] = _inv_softplus(hi - x)
        else:
            u[k] = x
    return u


def from_unbounded(u: Mapping, bounds: Mapping | None):
    """x = lo + (hi - lo) sigmoid(u), lo + softplus(u), hi - softplus(u) or u."""
    spec = _parse_bounds(u, bounds)
    x = {}
    for k, v in u.items():
        kind, lo, hi = spec[k]
        if kind == "both":
            x[k] = lo + (hi - lo) * jax.nn.sigmoid(v)
        elif kind == "lower":
            x[k] = lo + jax.nn.softplus(v)
        elif kind == "upper":
            x[k] = hi - jax.nn.softplus(v)
        else:
            x[k] = v
    return x


def _project(x: Mapping, bounds: Mapping | None):
    spec = _parse_bounds(x, bounds)
    return {k: jnp.clip(v, -jnp.inf if spec[k][1] is None else spec[k][1],
                        jnp.inf if spec[k][2] is None else spec[k][2]) for k, v in x.items()}


# ----------------------------------------------------------------------------
# fit
# ----------------------------------------------------------------------------
class FitResult(eqx.Module):
    """Result of :func:`fit`.

    params: the best iterate (lowest objective among those meeting the
        constraints to constraint_tol; lowest merit if none does); value,
        constraint, aux: there. last_params: the final iterate.
    history: dict of numpy arrays, one row per evaluated iterate: step,
        value, merit, grad_norm, constraint (rows, m), multiplier (rows, m),
        penalty, time (s since start), params (dict of arrays), aux (dict).
    n_evals: objective evaluations, each with its gradient (one per row plus
        one after every multiplier/penalty update).
    converged: the stopping test (value_tol / stop) fired.
    """

    params: dict
    value: float
    constraint: np.ndarray
    aux: dict
    last_params: dict
    history: dict
    n_evals: int
    converged: bool


_COMPILED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _frozen_bounds(bounds: Mapping) -> tuple:
    return tuple(sorted((k, None if v is None else tuple(None if b is None else float(b) for b in v))
                        for k, v in bounds.items()))


def _merit_fn(objective, has_aux, constraint, bounds, parametrization, method, mode):
    """Jitted ((merit, (value, aux, g)), grad_u) of (u, lam, mu); cached per objective
    so that repeated fits reuse one compiled program."""
    key = (has_aux, constraint, _frozen_bounds(bounds), parametrization, method, mode)
    try:
        cache = _COMPILED.setdefault(objective, {})
    except TypeError:  # not weak-referenceable
        cache = {}
    if key in cache:
        return cache[key]

    def merit(u, lam, mu):
        x = from_unbounded(u, bounds) if parametrization == "transform" else u
        out = objective(x)
        value, aux = out if has_aux else (out, {})
        if constraint is None:
            g = jnp.zeros((0,))
        else:
            g = jnp.atleast_1d(jnp.asarray(constraint(x, aux), dtype=jnp.float64)).reshape(-1)
        if method == "penalty":
            extra = 0.5 * mu * jnp.sum(jax.nn.relu(g) ** 2)
        else:  # PHR augmented Lagrangian for g <= 0
            extra = jnp.sum(jax.nn.relu(lam + mu * g) ** 2 - lam**2) / (2.0 * mu)
        return value + extra, (value, aux, g)

    fn = value_and_grad(merit, mode=mode, has_aux=True)
    cache[key] = (merit, fn)
    return merit, fn


def _tree_np(tree):
    return jax.tree.map(lambda a: np.asarray(a), tree)


def _stack(rows):
    return jax.tree.map(lambda *xs: np.stack(xs), *rows) if rows else {}


def fit(objective: Callable, init_params: Mapping, bounds: Mapping | None = None, *, steps: int = 50,
        learning_rate: float | Callable = 0.05, optimizer=None, has_aux: bool = False,
        constraint: Callable | None = None, method: str = "augmented_lagrangian", penalty: float = 10.0,
        penalty_growth: float = 4.0, max_penalty: float = 1e6, update_every: int = 20,
        constraint_tol: float = 1e-3, reset_optimizer: bool = False, lr_floor: float = 0.05,
        parametrization: str = "transform",
        mode: str = "forward", value_tol: float | None = None, stop: Callable | None = None,
        callback: Callable | None = None, b1: float = 0.5) -> FitResult:
    """Minimise ``objective(params)`` over a dict of parameters within bounds.

    Arguments:
        objective: params -> scalar, or -> (scalar, aux) with has_aux=True
            (e.g. design.objective). Compiled once (cached per function object).
        init_params: dict name -> float or array, strictly inside the bounds.
        bounds: dict name -> (lower, upper); None or +-inf for an open side;
            missing names are unbounded.
        steps: optimiser updates (at most steps + 1 evaluations of objective
            and gradient: the last iterate is evaluated too).
        learning_rate: float, or callable(step) -> float (a schedule, e.g.
            optax.cosine_decay_schedule(0.1, steps)), for the default optimiser,
            Adam, on the unconstrained variables u. A float decays (cosine) to
            lr_floor * learning_rate over the steps.
        b1: Adam's first-moment decay (0.5 by default: the usual 0.9 makes the
            iterates of constrained problems overshoot and orbit the optimum).
        optimizer: any optax GradientTransformation instead (learning_rate, b1 unused).
        constraint: (params, aux) -> array g, feasible where g <= 0.
        method: 'augmented_lagrangian' (PHR merit f + sum(max(0, lam + mu g)^2 -
            lam^2) / (2 mu)) or 'penalty' (f + mu/2 sum max(0, g)^2). Every
            update_every steps (an outer iteration) the multipliers become
            lam <- max(0, lam + mu g) (AL only) and mu *= penalty_growth (up to
            max_penalty) if the violation max(g) > constraint_tol did not fall
            below a quarter of the previous outer iteration's.
        penalty: initial mu.
        reset_optimizer: restart the optimiser's moments at every outer
            iteration (off by default: with Adam the restart's first steps are
            full-size jumps).
        parametrization: 'transform' (x = lo + (hi-lo) sigmoid(u), lo + softplus(u),
            hi - softplus(u) or u: the bounds can never be violated) or 'project'
            (optimise x itself and clip it to the bounds after every update).
        mode: 'forward' or 'reverse' differentiation (see value_and_grad).
        value_tol: stop once value <= value_tol with the constraints met.
        stop: callable(record) -> bool, another stopping test; record is a dict
            with step, value, merit, grad_norm, constraint, multiplier, penalty,
            time, params, aux of the current iterate.
        callback: callable(record) called after every evaluation.
    Returns: FitResult (its params lie within the bounds; full history).
    Raises: ValueError for bad bounds, initial values or options.
    """
    import optax

    require_x64()
    if method not in ("augmented_lagrangian", "penalty"):
        raise ValueError(f"method must be 'augmented_lagrangian' or 'penalty', got {method!r}")
    if parametrization not in ("transform", "project"):
        raise ValueError(f"parametrization must be 'transform' or 'project', got {parametrization!r}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if steps < 0 or update_every < 1:
        raise ValueError(f"need steps >= 0 and update_every >= 1, got {steps}, {update_every}")
    bounds = dict(bounds or {})
    x0 = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in init_params.items()}
    _parse_bounds(x0, bounds)
    u = to_unbounded(x0, bounds) if parametrization == "transform" else _project(x0, bounds)
    if callable(learning_rate):
        schedule = learning_rate
    else:
        def schedule(k, lr=float(learning_rate), n=max(steps, 1)):
            # cosine decay from lr to lr_floor * lr over the run
            return lr * (lr_floor + (1.0 - lr_floor) * 0.5 * (1.0 + math.cos(math.pi * min(k, n) / n)))
    if optimizer is None:
        opt = optax.inject_hyperparams(optax.adam)(learning_rate=float(schedule(0)), b1=b1)
    else:
        opt = optimizer

    def new_state(u, it):
        state = opt.init(u)
        return _set_lr(state, it)

    def _set_lr(state, it):
        if optimizer is None:
            state.hyperparams["learning_rate"] = jnp.asarray(float(schedule(it)))
        return state

    opt_state = new_state(u, 0)
    merit, fn = _merit_fn(objective, has_aux, constraint, bounds, parametrization, method, mode)
    # number of constraints, from the shapes alone (traces, does not compile or run)
    m = 0
    if constraint is not None:
        m = jax.eval_shape(merit, u, jnp.zeros((1,)), 1.0)[1][2].shape[0]
    lam = jnp.zeros((m,))
    mu = float(penalty)

    def to_x(u):
        return from_unbounded(u, bounds) if parametrization == "transform" else u

    rows = []
    t0 = time.perf_counter()
    converged = False
    last_violation = math.inf
    n_evals = 0
    for it in range(steps + 1):
        (merit_v, (value, aux, g)), grad = fn(u, lam, jnp.asarray(mu))
        n_evals += 1
        gnorm = float(np.sqrt(sum(float(jnp.sum(v**2)) for v in jax.tree.leaves(grad))))
        viol = float(jnp.max(g)) if m else -math.inf
        record = dict(step=it, value=float(value), merit=float(merit_v), grad_norm=gnorm,
                      constraint=np.asarray(g), multiplier=np.asarray(lam), penalty=mu,
                      time=time.perf_counter() - t0, params=_tree_np(to_x(u)), aux=_tree_np(aux))
        rows.append(record)
        if callback is not None:
            callback(record)
        feasible = viol <= constraint_tol
        if (value_tol is not None and feasible and float(value) <= value_tol) or (stop is not None and stop(record)):
            converged = True
            break
        if it == steps or not np.isfinite(float(merit_v)):
            break
        if m and it > 0 and it % update_every == 0:
            if method == "augmented_lagrangian":
                lam = jax.nn.relu(lam + mu * g)
            if viol > constraint_tol and viol > 0.25 * last_violation:
                mu = min(mu * penalty_growth, max_penalty)
            last_violation = max(viol, 0.0)
            if reset_optimizer:
                opt_state = new_state(u, it)
            # the merit changed: re-evaluate its gradient before stepping
            (merit_v, (value, aux, g)), grad = fn(u, lam, jnp.asarray(mu))
            n_evals += 1
        opt_state = _set_lr(opt_state, it)
        updates, opt_state = opt.update(grad, opt_state, u)
        u = optax.apply_updates(u, updates)
        if parametrization == "project":
            u = _project(u, bounds)

    history = {k: np.asarray([r[k] for r in rows]) for k in
               ("step", "value", "merit", "grad_norm", "penalty", "time")}
    history["constraint"] = np.stack([r["constraint"] for r in rows])
    history["multiplier"] = np.stack([r["multiplier"] for r in rows])
    history["params"] = _stack([r["params"] for r in rows])
    history["aux"] = _stack([r["aux"] for r in rows])
    viol = np.array([np.max(r["constraint"]) if r["constraint"].size else -np.inf for r in rows])
    ok = (viol <= constraint_tol) & np.isfinite(history["value"])
    if np.any(ok):
        idx = int(np.flatnonzero(ok)[np.argmin(history["value"][ok])])
    else:
        idx = int(np.nanargmin(history["merit"]))
    best = rows[idx]
    return FitResult(params=best["params"], value=best["value"], constraint=best["constraint"], aux=best["aux"],
                     last_params=rows[-1]["params"], history=history, n_evals=n_evals, converged=converged)


# ----------------------------------------------------------------------------
# root finding
# ----------------------------------------------------------------------------
class RootResult(eqx.Module):
    """Result of :func:`find_root`.

    x: the root; value: fun(x) - target there; slope: d fun/dx there (nan
    without derivatives); bracket: final (lo, hi) with a sign change;
    iterations: evaluations after the two bracket ends; converged: xtol or
    ftol met; history: dict of arrays x, value, slope, kind ('end', 'newton',
    'bisect', 'secant') per evaluation; aux: aux at x (has_aux).
    """

    x: float
    value: float
    slope: float
    bracket: tuple
    iterations: int
    converged: bool
    history: dict
    aux: Any


def _scalar_evaluator(fun, has_aux, mode):
    def split(out):
        return out if has_aux else (out, {})

    if mode is None:
        def ev(x):
            value, aux = split(fun(x))
            return value, jnp.nan * value, aux
    elif mode == "forward":
        def ev(x):
            def f(y):
                value, aux = split(fun(y))
                return value, aux

            (value, aux), (slope, _) = jax.jvp(f, (x,), (jnp.ones_like(x),))
            return value, slope, aux
    elif mode == "reverse":
        def ev(x):
            (value, aux), slope = jax.value_and_grad(lambda y: split(fun(y)), has_aux=True)(x)
            return value, slope, aux
    else:
        raise ValueError(f"mode must be 'forward', 'reverse' or None, got {mode!r}")
    return jax.jit(ev)


def find_root(fun: Callable, lo: float, hi: float, *, target: float = 0.0, xtol: float = 1e-4,
              ftol: float = 1e-8, max_iter: int = 30, mode: str | None = "forward", has_aux: bool = False,
              values: tuple | None = None, verbose: bool = False) -> RootResult:
    """Solve fun(x) = target for scalar x in a sign-changing bracket [lo, hi].

    Safeguarded Newton (Numerical Recipes' rtsafe): Newton steps on the exact
    derivative (forward or reverse mode) where they stay inside the current
    bracket and shrink fast enough, bisection otherwise; with mode=None a
    derivative-free Illinois regula falsi. The first step is the secant
    point of the bracket ends.

    Arguments:
        fun: x -> scalar (or (scalar, aux) with has_aux=True), pure and jittable.
        lo, hi: bracket with fun(lo) - target and fun(hi) - target of opposite sign.
        xtol: stop when the bracket (or the Newton step) is shorter; ftol: stop
            when |fun(x) - target| < ftol.
        max_iter: evaluations after the bracket ends (0 returns the first
            guess, the secant point of the bracket, unevaluated).
        values: optional known (fun(lo), fun(hi)) to skip the two end evaluations.
    Raises: ValueError if [lo, hi] does not bracket a root.
    """
    require_x64()
    lo, hi = float(lo), float(hi)
    if not hi > lo:
        raise ValueError(f"find_root: need lo < hi, got {lo}, {hi}")
    ev = _scalar_evaluator(fun, has_aux, mode)
    hist = dict(x=[], value=[], slope=[], kind=[])
    last_aux = {}

    def evaluate(x, kind):
        nonlocal last_aux
        v, s, aux = ev(jnp.asarray(x, dtype=jnp.float64))
        v, s = float(v) - target, float(s)
        last_aux = aux
        for k, val in zip(("x", "value", "slope", "kind"), (x, v, s, kind)):
            hist[k].append(val)
        if verbose:
            print(f"  find_root {kind:6s} x = {x:.10g}  f - target = {v:+.6e}  slope = {s:+.6e}")
        return v, s, aux

    if values is None:
        f_lo, s_lo, aux_lo = evaluate(lo, "end")
        f_hi, s_hi, aux_hi = evaluate(hi, "end")
    else:
        f_lo, f_hi = float(values[0]) - target, float(values[1]) - target
        s_lo = s_hi = math.nan
        aux_lo = aux_hi = {}
    if not (np.isfinite(f_lo) and np.isfinite(f_hi)) or f_lo * f_hi > 0:
        raise ValueError(f"find_root: [{lo}, {hi}] does not bracket a root: fun - target = {f_lo:+.4g}, {f_hi:+.4g}")
    if f_lo == 0.0 or f_hi == 0.0:
        x, v, s, aux = (lo, f_lo, s_lo, aux_lo) if f_lo == 0.0 else (hi, f_hi, s_hi, aux_hi)
        return RootResult(x=x, value=v, slope=s, bracket=(lo, hi), iterations=0, converged=True,
                          history={k: np.asarray(v_) for k, v_ in hist.items()}, aux=_tree_np(aux))
    # orient so that f(a) < 0 < f(b)
    a, b, fa, fb = (lo, hi, f_lo, f_hi) if f_lo < 0 else (hi, lo, f_hi, f_lo)
    x = a - fa * (b - a) / (fb - fa)
    width = abs(b - a)
    x = min(max(x, min(a, b) + 0.05 * width), max(a, b) - 0.05 * width)
    dx_old = dx = width
    kind = "secant"
    side = 0
    converged = False
    it = 0
    f, s, aux = math.nan, math.nan, {}  # nothing evaluated at x yet (max_iter = 0 returns the first guess)
    for it in range(1, max_iter + 1):
        f, s, aux = evaluate(x, kind)
        if abs(f) < ftol:
            converged = True
            break
        if f < 0:
            a, fa = x, f
            if mode is None and side == -1:
                fb *= 0.5
            side = -1
        else:
            b, fb = x, f
            if mode is None and side == 1:
                fa *= 0.5
            side = 1
        if abs(b - a) < xtol:
            converged = True
            break
        lo_b, hi_b = min(a, b), max(a, b)
        if mode is None:
            x_new = a - fa * (b - a) / (fb - fa)
            kind = "secant"
        else:
            newton_ok = np.isfinite(s) and s != 0.0
            x_new = x - f / s if newton_ok else math.nan
            if not (newton_ok and lo_b < x_new < hi_b and abs(2.0 * f) <= abs(dx_old * s)):
                x_new = 0.5 * (a + b)
                kind = "bisect"
            else:
                kind = "newton"
            dx_old, dx = dx, abs(x_new - x)
            if kind == "newton" and dx < xtol:
                x = x_new
                f, s, aux = evaluate(x, kind)
                converged = True
                break
        x = x_new
    return RootResult(x=float(x), value=float(f), slope=float(s), bracket=(min(a, b), max(a, b)),
                      iterations=it, converged=converged, history={k: np.asarray(v) for k, v in hist.items()},
                      aux=_tree_np(aux))
