"""Smooth field waveforms and their sums and products with pulses.

The applied field is e(t) E0 along z. Beside the piecewise-constant pulses of
``jaxves.pulses`` the amplitude may vary smoothly:

* ``Sine(frequency, phase)``: sin(2 pi f t + phase) (f cyclic, in units of 1/t_c);
* ``Decay(tau)``: exp(-t / tau) (a capacitor discharge);
* ``Sampled(times, values)``: a recorded trace, interpolated by the C1 cubic
  Hermite spline with Fritsch-Carlson-free centred slopes (Catmull-Rom on a
  non-uniform grid; the first and last slopes one-sided), held constant
  outside the record;

and any sum or product of these with pulses and numbers (``dc() * 0.5 + Sine(1.0)``,
``unipolar(10.0) * Sine(2.0)``): a ``Drive``. Every parameter is an array leaf
(differentiable: frequency, phase, decay time, sample values).

Stepping a drive: its segments are those of the union of the switch times of
its pulses (a jump of the field restarts the multistep history there, as for a
pulse); inside a segment the step size is at most ``time_scale / steps_per_scale``
(``time_scale``: the period of the fastest sine, the shortest decay time, the
shortest sample spacing; ``Numerics.steps_per_scale``), so the waveform is
resolved with no restart inside a segment and the scheme stays second order.
The amplitude of a step is e(t^{n+1}) with every pulse factor taken at its
segment's level (a step never straddles a switch).
"""
from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._checks import check_float_array, is_concrete
from . import stepping
from .pulses import Pulse

__all__ = ["Sine", "Decay", "Sampled", "Constant", "Drive", "Sum", "Product", "as_drive", "to_spec", "from_spec",
           "split_carrier", "stretch_time"]


class _Algebra:
    """``+`` and ``*`` between pulses, waveforms and numbers (a ``Sum`` or ``Product`` drive)."""

    def __add__(self, other):
        return Sum(as_drive(self), as_drive(other))

    __radd__ = __add__

    def __mul__(self, other):
        return Product(as_drive(self), as_drive(other))

    __rmul__ = __mul__


class Sine(eqx.Module, _Algebra):
    """sin(2 pi frequency t + phase); frequency > 0 (cyclic, 1/t_c), phase in radians."""

    frequency: jax.Array
    phase: jax.Array

    def __init__(self, frequency, phase=0.0):
        self.frequency = _positive(frequency, "frequency")
        self.phase = _finite(phase, "phase")

    def value(self, t):
        return jnp.sin(2.0 * jnp.pi * self.frequency * t + self.phase)

    @property
    def time_scale(self):
        return 1.0 / self.frequency

    def describe(self) -> str:
        return f"sin(2 pi {_fmt(self.frequency)} t + {_fmt(self.phase)})"


class Decay(eqx.Module, _Algebra):
    """exp(-t / tau); tau > 0 (units of t_c)."""

    tau: jax.Array

    def __init__(self, tau):
        self.tau = _positive(tau, "tau")

    def value(self, t):
        return jnp.exp(-t / self.tau)

    @property
    def time_scale(self):
        return self.tau

    def describe(self) -> str:
        return f"exp(-t/{_fmt(self.tau)})"


class Sampled(eqx.Module, _Algebra):
    """A recorded trace: values at strictly increasing times, C1 cubic Hermite in between
    (centred slopes, one-sided at the ends), constant outside [times[0], times[-1]]."""

    times: jax.Array
    values: jax.Array

    def __init__(self, times, values):
        t, v = check_float_array(times, "times").reshape(-1), check_float_array(values, "values").reshape(-1)
        if t.size != v.size or t.size < 2:
            raise ValueError(f"waveform: times and values must have the same length >= 2, got {t.size} and {v.size}")
        if is_concrete(t) and not (np.all(np.isfinite(np.asarray(t))) and np.all(np.diff(np.asarray(t)) > 0)):
            raise ValueError("waveform: times must be finite and strictly increasing")
        if is_concrete(v) and not np.all(np.isfinite(np.asarray(v))):
            raise ValueError("waveform: values must be finite (no NaN or inf)")
        self.times, self.values = t, v

    def value(self, t):
        x, y = self.times, self.values
        h = jnp.diff(x)
        secant = jnp.diff(y) / h
        inner = (secant[:-1] * h[1:] + secant[1:] * h[:-1]) / (h[:-1] + h[1:])
        slope = jnp.concatenate([secant[:1], inner, secant[-1:]])
        tc = jnp.clip(t, x[0], x[-1])
        i = jnp.clip(jnp.searchsorted(x, tc, side="right") - 1, 0, x.size - 2)
        s = (tc - x[i]) / h[i]
        h00, h10 = (1 + 2 * s) * (1 - s) ** 2, s * (1 - s) ** 2
        h01, h11 = s**2 * (3 - 2 * s), s**2 * (s - 1)
        return h00 * y[i] + h10 * h[i] * slope[i] + h01 * y[i + 1] + h11 * h[i] * slope[i + 1]

    @property
    def time_scale(self):
        return jnp.min(jnp.diff(self.times))

    def describe(self) -> str:
        return f"waveform({self.times.size} samples, {_fmt(self.times[0])}..{_fmt(self.times[-1])})"


class Constant(eqx.Module, _Algebra):
    """A constant factor or offset c."""

    c: jax.Array

    def __init__(self, c):
        self.c = _finite(c, "constant")

    def value(self, t):
        return jnp.broadcast_to(self.c, jnp.shape(t))

    @property
    def time_scale(self):
        return math.inf

    def describe(self) -> str:
        return _fmt(self.c)


class _PulseFactor(eqx.Module, _Algebra):
    """A piecewise-constant pulse inside a drive (its level is taken per segment)."""

    pulse: Pulse

    def value(self, t):
        return self.pulse.amplitude(t)

    @property
    def time_scale(self):
        return math.inf

    def describe(self) -> str:
        return self.pulse.describe()


class Drive(eqx.Module, _Algebra):
    """A sum or product of two drives (base of ``Sum`` and ``Product``); the stepping protocol
    of ``jaxves.solve`` (segments, steps, step times, restarts, labels)."""

    a: eqx.Module
    b: eqx.Module
    kind = "drive"

    def leaves(self):
        """The factors and terms (Sine, Decay, Sampled, Constant, pulses) of the drive."""
        return [x for part in (self.a, self.b) for x in (part.leaves() if isinstance(part, Drive) else [part])]

    @property
    def switch_times(self):
        """Sorted union of the switch times of its pulses."""
        times = [leaf.pulse.switch_times for leaf in self.leaves() if isinstance(leaf, _PulseFactor)]
        return jnp.sort(jnp.concatenate(times)) if times else jnp.zeros((0,), jnp.float64)

    @property
    def n_segments(self) -> int:
        return int(self.switch_times.shape[0]) + 1

    @property
    def time_scale(self):
        """The shortest time scale of its waveforms (inf for pulses only)."""
        scales = [leaf.time_scale for leaf in self.leaves()]
        if all(is_concrete(s) for s in scales):
            return min(float(s) for s in scales)
        return jnp.min(jnp.stack([jnp.asarray(s, jnp.float64) for s in scales]))

    def value(self, t):
        return self.combine(self.a.value(t), self.b.value(t))

    def amplitude(self, t):
        """e(t), vectorised over t."""
        return self.value(jnp.asarray(t, jnp.float64))

    __call__ = amplitude

    def steps(self, t_end, dt, ramp: tuple = ()) -> tuple:
        """Static steps per segment of the merged switch times (``stepping.segment_steps``)."""
        return stepping.segment_steps(self.switch_times, t_end, dt, ramp)

    def restarts(self, n_steps) -> np.ndarray:
        return stepping.segment_starts(n_steps)

    def step_values(self, t0, t1):
        """e at the step ends t1, with every pulse factor at its level on the step (t0, t1)."""
        return self.combine(_step_value(self.a, t0, t1), _step_value(self.b, t0, t1))

    def step_times(self, t_end, n_steps, ramp: tuple = ()):
        """(t_start, dt, level) per step on the merged switch times (``stepping.step_grid``)."""
        t0, dt, _ = stepping.step_grid(self.switch_times, t_end, n_steps, ramp)
        return t0, dt, self.step_values(t0, t0 + dt)

    def marks(self, t_end=None) -> list:
        """Switch marks of its pulses, for plots."""
        return sorted(m for leaf in self.leaves() if isinstance(leaf, _PulseFactor) for m in leaf.pulse.marks(t_end))

    def describe(self) -> str:
        parts = [p.describe() for p in (self.a, self.b)]
        if self.symbol == "*":  # a unit factor (DC or 1) says nothing
            parts = [p for p in parts if p not in ("DC", "1")] or ["DC"]
        return f" {self.symbol} ".join(parts)


class Sum(Drive):
    """e(t) = a(t) + b(t)."""

    symbol = "+"

    def combine(self, x, y):
        return x + y


class Product(Drive):
    """e(t) = a(t) b(t)."""

    symbol = "*"

    def combine(self, x, y):
        return x * y


_LEAVES = {"sine": (Sine, ("frequency", "phase")), "decay": (Decay, ("tau",)),
           "sampled": (Sampled, ("times", "values")), "constant": (Constant, ("c",))}
_OPS = {"+": Sum, "*": Product}


def to_spec(part) -> dict:
    """A JSON-ready description of a drive (data files), inverse of ``from_spec``."""
    if isinstance(part, Drive):
        return {"op": part.symbol, "a": to_spec(part.a), "b": to_spec(part.b)}
    if isinstance(part, _PulseFactor):
        p = part.pulse
        return {"pulse": {"switch_times": np.asarray(p.switch_times).tolist(), "levels": np.asarray(p.levels).tolist(),
                          "rise_time": p.rise_time, "kind": p.kind}}
    name = next(k for k, (cls, _) in _LEAVES.items() if isinstance(part, cls))
    return {name: {f: np.asarray(getattr(part, f)).tolist() for f in _LEAVES[name][1]}}


def from_spec(spec: dict):
    """The drive of a ``to_spec`` description."""
    if "op" in spec:
        return _OPS[spec["op"]](from_spec(spec["a"]), from_spec(spec["b"]))
    if "pulse" in spec:
        p = spec["pulse"]
        return _PulseFactor(Pulse(p["switch_times"], p["levels"], p["rise_time"], p["kind"]))
    (name, fields), = spec.items()
    cls, names = _LEAVES[name]
    return cls(*(fields[f] for f in names))


def as_drive(x):
    """A pulse, waveform, drive or number as a part of a drive."""
    if isinstance(x, Pulse):
        return _PulseFactor(x)
    if isinstance(x, (int, float)) or (hasattr(x, "shape") and jnp.ndim(x) == 0):
        return Constant(x)
    if isinstance(x, (Sine, Decay, Sampled, Constant, _PulseFactor, Drive)):
        return x
    raise TypeError(f"cannot combine {type(x).__name__} with a field waveform")


def split_carrier(drive):
    """(envelope drive, frequency) of an AC drive e(t) = envelope(t) sin(2 pi f t + phase): a product
    of exactly one Sine and other factors (pulses, decays, samples, constants), as ``pulses.ac``
    builds; ValueError for any other drive (a sum, two sines, no sine)."""
    def factors(part):
        if isinstance(part, Product):
            return factors(part.a) + factors(part.b)
        if isinstance(part, Sum):
            raise ValueError("the averaged field model needs an AC drive envelope(t) * sin(2 pi f t), "
                             f"not a sum ({drive.describe()})")
        return [part]

    parts = factors(drive) if isinstance(drive, Drive) else [drive]
    sines = [p for p in parts if isinstance(p, Sine)]
    if len(sines) != 1:
        raise ValueError("the averaged field model needs exactly one AC factor (pulses.ac or an envelope times "
                         f"waveforms.Sine); got {getattr(drive, 'describe', lambda: repr(drive))()}")
    others = [p for p in parts if p is not sines[0]] + [Constant(1.0)]
    envelope = others[0]
    for p in others[1:]:
        envelope = Product(envelope, p)
    return envelope, sines[0].frequency


def stretch_time(drive, factor):
    """The pulse or drive on a time axis stretched by ``factor``: e'(t) = e(t / factor) (every switch
    time, decay time and sample time times factor, every frequency over it). ``factor`` may be traced
    (a fit that moves t_c = a C_m / sigma_e rescales a pulse given in seconds); a pulse's rise time is
    static, so with a rise time the factor must be concrete."""
    if isinstance(drive, Pulse):
        if drive.rise_time and not is_concrete(factor):
            raise ValueError("stretch_time: a pulse with a rise time (static) needs a concrete factor; "
                             "use rise_time = 0 to fit parameters that change t_c = a C_m / sigma_e")
        rise = drive.rise_time * float(factor) if drive.rise_time else 0.0
        return Pulse(drive.switch_times * factor, drive.levels, rise, drive.kind)
    if isinstance(drive, Sine):
        return Sine(drive.frequency / factor, drive.phase)
    if isinstance(drive, Decay):
        return Decay(drive.tau * factor)
    if isinstance(drive, Sampled):
        return Sampled(drive.times * factor, drive.values)
    if isinstance(drive, Constant):
        return drive
    if isinstance(drive, _PulseFactor):
        return _PulseFactor(stretch_time(drive.pulse, factor))
    if isinstance(drive, Drive):
        return type(drive)(stretch_time(drive.a, factor), stretch_time(drive.b, factor))
    raise TypeError(f"stretch_time: not a pulse or drive: {type(drive).__name__}")


def _step_value(part, t0, t1):
    """A part's value on the step (t0, t1): pulses at their segment level (the step midpoint, or
    the step end with a rise time), waveforms at the step end."""
    if isinstance(part, Drive):
        return part.step_values(t0, t1)
    if isinstance(part, _PulseFactor) and part.pulse.rise_time == 0:
        return part.pulse.amplitude(0.5 * (t0 + t1))
    return part.value(t1)


def _finite(x, name):
    x = check_float_array(x, name)
    if x.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {x.shape}")
    if is_concrete(x) and not np.isfinite(float(x)):
        raise ValueError(f"{name} must be finite, got {float(x)!r}")
    return x


def _positive(x, name):
    x = _finite(x, name)
    if is_concrete(x) and not float(x) > 0:
        raise ValueError(f"{name} = {float(x)!r} is outside the valid range (0, inf)")
    return x


def _fmt(x) -> str:
    return f"{float(x):.6g}" if is_concrete(x) else "?"
