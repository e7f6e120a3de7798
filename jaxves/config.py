"""Physical and numerical parameters as immutable pytrees, and their valid values.

Physics holds what a user sweeps or differentiates (array leaves); Numerics
holds what changes the compiled program (static fields). ``RANGES`` and
``CHOICES`` declare the valid values of every field once: the constructors,
the configuration-file reader and the command line (jaxves.cli) check against
them through :func:`field_problem`.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._checks import format_interval, in_range, is_concrete
from .compilation import COMPILES

SCHEMES = ("sbdf1", "sbdf2")
SYMMETRIES = ("auto", "mirror", "none")
FIELD_MODELS = ("auto", "resolved", "averaged")
NODES_PER_PANEL = (1, 2, 4)
#: n (intervals of the generating curve) must be a multiple of this
N_MULTIPLE = 4

#: field -> (low, high, low_open, high_open) of the valid values of the Physics and Numerics fields
RANGES = {
    "nu": (0.0, 1.0, True, True),
    "chi": (0.0, math.inf, True, False),
    "beta": (0.0, math.inf, False, False),
    "sigma_r": (0.0, math.inf, True, False),
    "lam": (0.0, math.inf, True, False),
    "eps_r": (0.0, math.inf, True, False),
    "conductance": (0.0, math.inf, False, False),
    "n": (8, math.inf, False, False),
    "dt": (0.0, 1.0, True, False),
    "panel_order": (4, 64, False, False),
    "reparametrize_threshold": (0.0, 10.0, False, False),
    "filter_strength": (0.0, 100.0, False, False),
    "max_area_drift": (0.0, 1.0, True, False),
    "max_volume_drift": (0.0, 1.0, True, False),
    "switch_start": (0.0, 1.0, False, False),
    "switch_window": (0.0, 1e3, False, False),
    "steps_per_scale": (4, math.inf, False, False),
    "field_tolerance": (0.0, 1.0, True, False),
    "rtol": (0.0, 0.1, False, False),
    "atol": (0.0, 0.1, True, False),
    "max_steps": (1, math.inf, False, False),
}
#: fields with a fixed set of values
CHOICES = {"scheme": SCHEMES, "symmetry": SYMMETRIES, "nodes_per_panel": NODES_PER_PANEL, "field_model": FIELD_MODELS,
           "compile": ("auto",) + COMPILES}


class Physics(eqx.Module):
    """Dimensionless parameters of the seed model (Sec. II of the seed paper).

    nu: reduced volume 3 sqrt(4 pi) V / A^(3/2).
    chi: bending rigidity C_m kappa_b / (sigma_e mu_e a^2) (= 1/t_b).
    beta: field strength a C_m eps_e eps0 E0^2 / (sigma_e mu_e) (= 1/t_h).
    sigma_r: conductivity ratio sigma_i / sigma_e.
    lam: viscosity ratio mu_i / mu_e.
    eps_r: permittivity ratio eps_i / eps_e.
    conductance: membrane conductance g in d phi_m/dt = E_n,out - g phi_m (with poration: that
        of the resting membrane).
    poration: a ``jaxves.Poration`` (pores open where the TMP exceeds ~V_ep and raise the local
        conductance), or None (default): no pores, the program without poration.
    Valid values: ``RANGES``.
    """

    nu: float = 0.9
    chi: float = 0.01
    beta: float = 2.0
    sigma_r: float = 0.1
    lam: float = 1.0
    eps_r: float = 1.0
    conductance: float = 0.0
    poration: Any = None

    def __check_init__(self):
        _check_fields(self)
        from .poration import Poration

        if self.poration is not None and not isinstance(self.poration, Poration):
            raise TypeError(f"poration must be a jaxves.Poration or None, got {type(self.poration).__name__}")

    @property
    def t_m(self):
        """Membrane charging time t_m = 1/2 + 1/sigma_r (sphere, Schwan)."""
        return 0.5 + 1.0 / self.sigma_r

    @property
    def viscous_single(self):
        """Single-layer prefactor 1/(4 pi (1 + lam)) of the boundary integral equation."""
        return 1.0 / (4.0 * jnp.pi * (1.0 + self.lam))

    def is_unit_viscosity_ratio(self) -> bool:
        """True when lam == 1 is known at trace time (double layer not needed)."""
        return is_concrete(self.lam) and float(self.lam) == 1.0


class Numerics(eqx.Module):
    """Discretisation and time-stepping settings (all static).

    Valid values: ``RANGES`` and ``CHOICES``; n is also a multiple of ``N_MULTIPLE``.

    n: number of intervals of the generating curve; fields live on n + 1 nodes
        from pole to pole.
    dt: target time step (each pulse segment uses segment_length / ceil(length / dt)).
    scheme: 'sbdf1' (first order) or 'sbdf2' (second order) semi-implicit BDF.
    panel_order: Gauss-Legendre points per quadrature panel.
    nodes_per_panel: node intervals per quadrature panel (1, 2 or 4, dividing n):
        the curve is integrated over n / nodes_per_panel panels.
    reparametrize: redistribute nodes to equal arclength when their spacing
        becomes uneven by more than reparametrize_threshold (relative).
    filter_strength: exponential filter exp(-s (k/n)^36) applied to the shape each
        step (0 disables).
    max_area_drift, max_volume_drift: relative drifts that stop a run as unstable.
    symmetry: 'mirror' uses the up-down mirror symmetry of the case (shape
        symmetric about z = 0; the uniform axial field keeps it): kernel rows are
        evaluated for the upper half of the targets only, the rest mirrored
        (jaxves.quadrature), and the state is symmetrised each step; about 1.4x
        faster per step. 'none': the general path. 'auto' (default): the entry
        points (simulate, sweeps, pulse design) choose 'mirror' when the initial
        shape is symmetric to 1e-10 and 'none' otherwise; the pure functions
        (integrate.make_step) read 'auto' as 'none'; ``jaxves.solve`` resolves it on a
        concrete initial shape and reads it as 'none' for a traced one.
    switch_start, switch_window: graded steps at the start of every pulse
        segment (t = 0 and each switch): the first step is switch_start * dt,
        each next one 1 + (1 - switch_start) dt / switch_window times larger,
        until they reach dt, so that the steps grow linearly in time over
        about switch_window time units (switch_start = 0 or 1, or
        switch_window = 0: equal steps). Resolves the transients after a
        switch (after a reversal or switch-off of a charged membrane the
        tension is strongly negative for about one time unit) and makes the
        first-order restart step small. A window fixed in time (not in steps)
        makes dt -> dt/2 halve every step: clean convergence orders. Measured
        on 12 BP(w, w) pulses (beta 1.5-4, w = 1-3 t_m) at n = 24, dt = 0.05
        (benchmarks/reversal_steps.py): a window of 0.2 lets 5 runs stop with
        area drift > 1 % within 1.5 time units of the reversal, 0.5 lets 2
        stop, 1.0 none, and all sequences match dt = 0.025. The growth per
        step stays below 2 (window >= dt), well inside the zero-stability
        bound 1 + sqrt(2) of variable-step BDF2. Cost: about 2.2 window / dt
        extra steps per switch; a segment much shorter than the window takes
        steps of about switch_start * dt throughout (use switch_window = 0,
        equal steps, when dt alone resolves the switch, e.g. dt = 1e-5).
    steps_per_scale: steps per time scale of a smooth waveform (the period of an
        AC field, a decay time, a sample spacing; ``jaxves.waveforms``): the step is
        at most min(dt, time_scale / steps_per_scale).
    field_model: 'resolved' (the field and the membrane charging in time), 'averaged'
        (an AC drive, envelope(t) sin(2 pi f t): the steady-periodic TMP phasor on the
        current shape and the period-averaged Maxwell traction; steps follow the envelope
        and the shape, not the period; ``jaxves.electric.ElectricOperator.periodic_charge``),
        or 'auto': 'averaged' where its measured aspect-ratio error bound is within
        field_tolerance, else 'resolved' (``jaxves.fieldmodel``).
    field_tolerance: the aspect-ratio error the 'auto' field model accepts from the
        averaged model.
    rtol, atol: error-controlled steps where rtol > 0 (``jaxves.adaptive``): each step's local
        error estimate is kept below atol + rtol |x| (shape and TMP, RMS over the nodes); dt is
        then the largest step and min(switch_start * dt, sqrt(atol + rtol)) the first step of
        every pulse segment. rtol = 0 (default): the planned fixed steps above.
    max_steps: attempted steps (accepted and rejected) an error-controlled run may take.
    compile: how the stepping program is compiled: 'optimised' (XLA's full optimisation), 'quick'
        (``jaxves.compilation.QUICK``: XLA's loop emitters, LLVM -O1; on the CPU ~0.55x the XLA compile
        time at ~1.5x the time per step), 'unoptimised' (``UNOPTIMISED``: LLVM -O0, ~0.3x the compile
        at ~3x the step) or 'auto' (default): the entry points that plan their steps
        (``jaxves.solve``, ``jaxves.simulate``, sweeps) take the compile whose measured compile plus
        steps is shortest for the steps planned (``jaxves.compilation.chosen``; docs/speed.md), and
        'optimised' where the count is not known before the run (error-controlled steps) and for fits.
    """

    n: int = eqx.field(static=True, default=32)
    dt: float = eqx.field(static=True, default=0.01)
    scheme: str = eqx.field(static=True, default="sbdf2")
    panel_order: int = eqx.field(static=True, default=16)
    nodes_per_panel: int = eqx.field(static=True, default=4)
    reparametrize: bool = eqx.field(static=True, default=True)
    reparametrize_threshold: float = eqx.field(static=True, default=0.05)
    filter_strength: float = eqx.field(static=True, default=0.0)
    max_area_drift: float = eqx.field(static=True, default=0.01)
    max_volume_drift: float = eqx.field(static=True, default=0.01)
    switch_start: float = eqx.field(static=True, default=0.05)
    switch_window: float = eqx.field(static=True, default=1.0)
    symmetry: str = eqx.field(static=True, default="auto")
    steps_per_scale: int = eqx.field(static=True, default=32)
    field_model: str = eqx.field(static=True, default="auto")
    field_tolerance: float = eqx.field(static=True, default=1e-3)
    rtol: float = eqx.field(static=True, default=0.0)
    atol: float = eqx.field(static=True, default=1e-6)
    max_steps: int = eqx.field(static=True, default=100_000)
    compile: str = eqx.field(static=True, default="auto")

    def __check_init__(self):
        _check_fields(self)
        if self.n % self.nodes_per_panel:
            raise ValueError(f"nodes_per_panel = {self.nodes_per_panel} must divide n = {self.n}")
        if 0 < self.switch_window < self.dt and not self.adaptive:
            raise ValueError(f"switch_window = {self.switch_window} must be 0 (equal steps) or >= dt = {self.dt} "
                             "(the graded steps then grow by at most 2x per step)")

    @property
    def adaptive(self) -> bool:
        """True when the steps are error-controlled (rtol > 0)."""
        return self.rtol > 0

    def require_fixed_steps(self, what: str) -> None:
        """Refuse error-controlled steps where ``what`` plans fixed steps (before any compile)."""
        if self.adaptive:
            raise ValueError(f"{what} takes planned fixed steps: numerics.rtol = {self.rtol} must be 0 there "
                             "(error-controlled steps run through jaxves.solve)")

    @property
    def mirror(self) -> bool:
        """True when the mirror-symmetric fast path is on (symmetry == 'mirror')."""
        return self.symmetry == "mirror"

    def ramp(self) -> tuple:
        """Relative sizes (step / dt) of the graded first steps of every pulse segment."""
        if self.switch_window == 0:
            return ()
        growth = self.switch_growth
        sizes, h = [], self.switch_start
        while 0 < h < 1.0 - 1e-12:
            sizes.append(h)
            h *= growth
        return tuple(sizes)

    @property
    def switch_growth(self) -> float:
        """Ratio of consecutive graded steps, 1 + (1 - switch_start) dt / switch_window."""
        if self.switch_window == 0:
            return 1.0
        return 1.0 + (1.0 - self.switch_start) * self.dt / self.switch_window


#: the scalar fields of Physics (poration is a model of its own, checked by jaxves.Poration)
PHYSICS_FIELDS = tuple(f.name for f in dataclasses.fields(Physics) if f.name != "poration")
NUMERICS_FIELDS = tuple(f.name for f in dataclasses.fields(Numerics))
#: field -> type of its default value (float, int, bool or str): what the field accepts
FIELD_TYPES = {name: type(getattr(cls, name)) for cls, names in ((Physics, PHYSICS_FIELDS), (Numerics, NUMERICS_FIELDS))
               for name in names}


def field_problem(name: str, value) -> str:
    """Why ``value`` is not valid for the Physics or Numerics field ``name``, or '' if it is.

    The text continues "name = value ...", e.g. 'is outside the valid range (0, 1)',
    'must be an integer', "is not one of 'sbdf1', 'sbdf2'". Arrays are checked
    element by element; tracers are not checked.
    """
    kind = FIELD_TYPES[name]
    choices = CHOICES.get(name)
    listed = ", ".join(map(repr, choices)) if choices else ""
    if kind is bool:
        return "" if isinstance(value, (bool, np.bool_)) else "must be true or false"
    if kind is str:
        if not isinstance(value, str):
            return f"must be a string, one of {listed}"
        return "" if value in choices else f"is not one of {listed}"
    if not is_concrete(value):
        return ""
    if isinstance(value, (str, bool, np.bool_)) or np.asarray(value).dtype.kind not in "iuf":
        return "must be a number"
    if kind is int and not isinstance(value, (int, np.integer)):
        return "must be an integer"
    if choices:
        return "" if value in choices else f"is not one of {listed}"
    if not in_range(value, *RANGES[name]):
        return f"is outside the valid range {format_interval(*RANGES[name])}"
    if name == "n" and value % N_MULTIPLE:
        return f"must be a multiple of {N_MULTIPLE} in {format_interval(*RANGES['n'])}"
    return ""


def _check_fields(module) -> None:
    """ValueError naming the first field of ``module`` whose value is not valid (``field_problem``)."""
    for name in PHYSICS_FIELDS if isinstance(module, Physics) else NUMERICS_FIELDS:
        value = getattr(module, name)
        problem = field_problem(name, value)
        if problem:
            shown = repr(value) if isinstance(value, str) else value
            raise ValueError(f"{name} = {shown} {problem}")
