"""Pulse shapes of the applied field: piecewise-constant amplitude e(t).

The applied field is ``e(t) * E0`` along z (dimensionless: far field
``phi -> -e(t) z``).  Maxwell stresses are quadratic in the field, so the
effective field strength at time t is ``beta * e(t)**2``.

A :class:`Pulse` stores ``k`` switch times and ``k + 1`` levels:

* ``levels[0]`` holds on ``[0, switch_times[0])``,
* ``levels[i]`` holds on ``[switch_times[i-1], switch_times[i])``,
* ``levels[k]`` holds after the last switch (forever).

The amplitude is right-continuous: at a switch time the new level applies.
With ``rise_time > 0`` every switch in ``switch_times`` becomes a linear ramp
of duration ``rise_time`` *starting* at the switch time (the field is taken to
be at ``levels[0]`` already at t = 0: the initial turn-on is instantaneous).

Steps: ``steps``, ``step_times`` and ``restarts`` lay a static grid of steps on the
segments (``jaxves.stepping``: graded steps after every switch, then equal steps,
smooth in the switch times, no event handling).

Switch times and levels are array leaves (differentiable); ``rise_time`` and
``kind`` (used by :meth:`Pulse.describe`) are static.
"""
from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import stepping
from ._checks import check_float_array, concrete_np, is_concrete, need_concrete

__all__ = [
    "Pulse",
    "dc",
    "unipolar",
    "bipolar",
    "two_step",
    "schedule",
    "ac",
    "exponential",
    "waveform",
]

KINDS = ("dc", "unipolar", "bipolar", "two_step", "schedule")


# ----------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------
def _check_width(func: str, name: str, value) -> None:
    """ValueError unless value is a finite number >= 0 (skipped for tracers)."""
    v = concrete_np(value)
    if v is None:
        return
    if v.shape != ():
        raise ValueError(f"{func}: {name} must be a scalar, got shape {v.shape}")
    if not np.isfinite(v) or v < 0:
        raise ValueError(
            f"{func}: {name} must be a finite number in [0, inf), got {float(v)!r}"
        )


def _as_scalar(x, name):
    """x as a float64 scalar: numpy where concrete (building a pulse then compiles nothing)."""
    x = check_float_array(x, name)
    if x.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {x.shape}")
    return np.asarray(x) if is_concrete(x) else x


def _xp(*values):
    """numpy where every value is concrete, else jax.numpy."""
    return np if all(is_concrete(v) for v in values) else jnp


def _fmt(x) -> str:
    v = concrete_np(x)
    if v is None:
        return "?"
    return f"{float(v):.6g}"


# ----------------------------------------------------------------------------
# Pulse
# ----------------------------------------------------------------------------
class Pulse(eqx.Module):
    """Piecewise-constant field amplitude e(t) (see the module docstring).

    Args:
        switch_times: shape (k,), non-decreasing, >= 0 (may be empty: DC-like).
        levels: shape (k + 1,), the level before the first switch, between
            switches and after the last switch.
        rise_time: duration of the linear ramp at each switch (static, >= 0).
        kind: one of 'dc', 'unipolar', 'bipolar', 'two_step', 'schedule'
            (static; only used by :meth:`describe`).
    """

    switch_times: jax.Array
    levels: jax.Array
    rise_time: float = eqx.field(static=True, default=0.0)
    kind: str = eqx.field(static=True, default="schedule")

    def __init__(self, switch_times, levels, rise_time: float = 0.0, kind: str = "schedule"):
        s = check_float_array(switch_times, "switch_times")
        lv = check_float_array(levels, "levels")
        if s.ndim != 1:
            s = s.reshape(-1) if s.size else jnp.zeros((0,), jnp.float64)
        if lv.ndim != 1:
            lv = lv.reshape(-1)
        if lv.shape[0] != s.shape[0] + 1:
            raise ValueError(
                f"Pulse: levels must have len(switch_times) + 1 = {s.shape[0] + 1} entries, "
                f"got {lv.shape[0]}"
            )
        if not is_concrete(rise_time):
            raise TypeError("Pulse: rise_time is a static float and cannot be traced")
        rise_time = float(rise_time)
        if not math.isfinite(rise_time) or rise_time < 0:
            raise ValueError(f"Pulse: rise_time must be a finite number in [0, inf), got {rise_time!r}")
        if kind not in KINDS:
            raise ValueError(f"Pulse: kind must be one of {KINDS}, got {kind!r}")
        sn = concrete_np(s)
        if sn is not None and sn.size:
            if not np.all(np.isfinite(sn)):
                raise ValueError(f"Pulse: switch_times must be finite, got {sn.tolist()}")
            if np.any(sn < 0):
                raise ValueError(f"Pulse: switch_times must be in [0, inf), got {sn.tolist()}")
            if np.any(np.diff(sn) < 0):
                raise ValueError(f"Pulse: switch_times must be non-decreasing, got {sn.tolist()}")
        ln = concrete_np(lv)
        if ln is not None and not np.all(np.isfinite(ln)):
            raise ValueError(f"Pulse: levels must be finite, got {ln.tolist()}")
        self.switch_times = s
        self.levels = lv
        self.rise_time = rise_time
        self.kind = kind

    #: a piecewise-constant pulse has no smooth time scale: its steps are limited by numerics.dt only
    time_scale = math.inf

    def __add__(self, other):
        """A drive (``jaxves.waveforms.Sum``): this pulse plus a pulse, waveform or number."""
        return waveforms.as_drive(self) + other

    __radd__ = __add__

    def __mul__(self, other):
        """A drive (``jaxves.waveforms.Product``): this pulse times a pulse, waveform or number."""
        return waveforms.as_drive(self) * other

    __rmul__ = __mul__

    # -- basic info ---------------------------------------------------------
    @property
    def n_switches(self) -> int:
        """k, the number of level changes."""
        return int(self.switch_times.shape[0])

    @property
    def n_segments(self) -> int:
        """k + 1, the number of constant-level segments."""
        return self.n_switches + 1

    def padded(self, count: int, t_end) -> Pulse:
        """The same amplitude on [0, t_end] with ``count`` >= k switches (kind 'schedule'): the extra
        switches, at 2T, 3T, ... with T = max(t_end, last switch), keep the last level. Pulses padded
        to one count share one compiled error-controlled program and stack into one batched Pulse."""
        extra = int(count) - self.n_switches
        if extra < 0:
            raise ValueError(f"padded: count = {count} is below the pulse's {self.n_switches} switches")
        after = jnp.max(jnp.append(self.switch_times, jnp.asarray(t_end, self.switch_times.dtype)))
        times = jnp.concatenate([self.switch_times, after * jnp.arange(2.0, 2.0 + extra)])
        levels = jnp.concatenate([self.levels, jnp.broadcast_to(self.levels[-1], (extra,))])
        return Pulse(times, levels, self.rise_time, "schedule")

    # -- amplitude ------------------------------------------------------------
    def amplitude(self, t):
        """e(t), vectorised over t (any shape).  Right-continuous at switches;
        with rise_time > 0 each switch is a linear ramp over
        [switch, switch + rise_time]."""
        t = jnp.asarray(t, dtype=self.levels.dtype)
        return _amplitude_impl(self.switch_times, self.levels, t, self.rise_time)

    __call__ = amplitude

    # -- the step grid (jaxves.stepping) -------------------------------------
    def segments(self, t_end):
        """(starts, ends, levels) of the k + 1 segments clipped to [0, t_end] (``stepping.segments``)."""
        return (*stepping.segments(self.switch_times, t_end), self.levels)

    def steps(self, t_end, dt, ramp: tuple = ()) -> tuple:
        """Static step counts per segment for a target step size dt (``stepping.segment_steps``)."""
        return stepping.segment_steps(self.switch_times, t_end, dt, ramp)

    def restarts(self, n_steps) -> np.ndarray:
        """True on the first step of every segment, where the field jumps and the time stepper
        restarts its multistep history (``stepping.segment_starts``)."""
        return stepping.segment_starts(n_steps)

    def step_times(self, t_end, n_steps, ramp: tuple = ()):
        """(t_start, dt, level) per step (``stepping.step_grid``). With rise_time == 0 the level of
        a step is its segment's level; with rise_time > 0 the amplitude at the step end, which lags
        the ramp by at most one step: use dt << rise_time to resolve the ramp."""
        t0, dt, seg = stepping.step_grid(self.switch_times, t_end, n_steps, ramp)
        if self.rise_time > 0:
            return t0, dt, self.amplitude(t0 + dt)
        levels = concrete_np(self.levels) if isinstance(t0, np.ndarray) else None  # a concrete plan stays numpy
        return t0, dt, (self.levels if levels is None else levels)[seg]

    # -- plotting / diagnostics helpers ----------------------------------------
    def end_of_field(self, t_end=None):
        """Earliest time after which e(t) = 0 forever (inf if the last level is
        nonzero, e.g. DC; includes the final ramp with rise_time > 0).

        With t_end given, only [0, t_end] is considered: inf if the field is
        still on at t_end.  Returns a Python float for concrete pulses, a jnp
        scalar otherwise."""
        s, lv = self.switch_times, self.levels
        k = s.shape[0]
        idx = jnp.arange(k + 1)
        active = lv != 0
        if t_end is not None:
            seg_start = jnp.concatenate([jnp.full((1,), -jnp.inf, lv.dtype), s])
            active = active & (seg_start < t_end)
        m = jnp.max(jnp.where(active, idx, -1))
        if k:
            end = s[jnp.clip(m, 0, k - 1)] + self.rise_time
        else:
            end = jnp.zeros((), lv.dtype)
        end = jnp.where(m == k, jnp.inf, end)
        if t_end is not None:
            end = jnp.where(end > t_end, jnp.inf, end)
        end = jnp.where(m < 0, 0.0, end)
        e = concrete_np(end)
        return float(e) if e is not None else end

    def marks(self, t_end=None) -> list:
        """[(time, label), ...] at the switches (for plots), labels
        'reversal', 'pulse end', 'field reduced', 'field increased',
        'field on'.  Switches after t_end (if given) are left out."""
        v = need_concrete("Pulse.marks", switch_times=self.switch_times, levels=self.levels)
        s, lv = v["switch_times"], v["levels"]
        out = []
        for j, tj in enumerate(s):
            if t_end is not None and tj > t_end:
                continue
            a, b = lv[j], lv[j + 1]
            if a == b:
                continue
            if b == 0:
                label = "pulse end"
            elif a * b < 0:
                label = "reversal"
            elif a == 0:
                label = "field on"
            elif abs(b) < abs(a):
                label = "field reduced"
            else:
                label = "field increased"
            out.append((float(tj), label))
        return out

    def describe(self) -> str:
        """Short label: 'DC', 'UP(10.5)', 'BP(5.25,5.25)',
        'two-step(17,4,ratio=0.35)', 'schedule(0:1,5:-1,10:0)'."""
        s, lv = concrete_np(self.switch_times), concrete_np(self.levels)  # numpy: no program compiled
        if s is None or lv is None:  # traced: every number is '?'
            s, lv = self.switch_times, self.levels
        if self.kind == "dc":
            level = concrete_np(lv[0])
            base = "DC" if level is None or float(level) == 1.0 else f"DC({_fmt(level)})"
        elif self.kind == "unipolar":
            base = f"UP({_fmt(s[0])})"
        elif self.kind == "bipolar":
            base = f"BP({_fmt(s[0])},{_fmt(s[1] - s[0])})"
        elif self.kind == "two_step":
            base = f"two-step({_fmt(s[0])},{_fmt(s[1] - s[0])},ratio={_fmt(lv[1] ** 2)})"
        else:
            times = [0.0] + [s[i] for i in range(s.shape[0])]
            parts = [f"{_fmt(t)}:{_fmt(lv[i])}" for i, t in enumerate(times)]
            base = "schedule(" + ",".join(parts) + ")"
        if self.rise_time > 0:
            base += f" rise={self.rise_time:.6g}"
        return base


# ----------------------------------------------------------------------------
# jitted kernels (one compiled program each instead of many eager ops; they
# inline into any enclosing jit/grad/vmap)
# ----------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("rise_time",))
def _amplitude_impl(s, lv, t, rise_time):
    if s.shape[0] == 0:
        return jnp.broadcast_to(lv[0], t.shape)
    x = t[..., None] - s  # (..., k)
    if rise_time == 0.0:
        return lv[jnp.sum(x >= 0, axis=-1)]
    w = jnp.clip(x / rise_time, 0.0, 1.0)
    # ramps that are complete form a prefix (s sorted): take their level
    # exactly, and add the ramps still in progress.
    done = jnp.sum(x >= rise_time, axis=-1)
    jumps = lv[1:] - lv[:-1]
    pending = jnp.arange(s.shape[0]) >= done[..., None]
    return lv[done] + jnp.sum(jnp.where(pending, jumps * w, 0.0), axis=-1)


# ----------------------------------------------------------------------------
# constructors (public API)
# ----------------------------------------------------------------------------
def dc(rise_time: float = 0.0) -> Pulse:
    """Constant field, level 1 forever.  (rise_time is accepted for a uniform
    signature; DC has no switches, so it has no effect.)"""
    return Pulse(jnp.zeros((0,), jnp.float64), jnp.ones((1,), jnp.float64), rise_time, "dc")


def unipolar(width, rise_time: float = 0.0) -> Pulse:
    """UP(width): level 1 on [0, width), then 0.  width in [0, inf)."""
    _check_width("unipolar", "width", width)
    w = _as_scalar(width, "width")
    return Pulse(w[None], np.array([1.0, 0.0]), rise_time, "unipolar")


def bipolar(d1, d2, rise_time: float = 0.0) -> Pulse:
    """BP(d1, d2): +1 on [0, d1), -1 on [d1, d1 + d2), then 0.  d1, d2 in [0, inf)."""
    _check_width("bipolar", "d1", d1)
    _check_width("bipolar", "d2", d2)
    a, b = _as_scalar(d1, "d1"), _as_scalar(d2, "d2")
    return Pulse(_xp(a, b).stack([a, a + b]), np.array([1.0, -1.0, 0.0]), rise_time, "bipolar")


def two_step(width1, width2, ratio, rise_time: float = 0.0) -> Pulse:
    """Strong-then-weak pulse of one sign: level 1 on [0, width1), then
    sqrt(ratio) on [width1, width1 + width2), then 0.

    ratio = beta2 / beta1 in [0, inf): the force (proportional to e^2) drops by
    that factor in the second step."""
    _check_width("two_step", "width1", width1)
    _check_width("two_step", "width2", width2)
    _check_width("two_step", "ratio", ratio)
    a, b, q = _as_scalar(width1, "width1"), _as_scalar(width2, "width2"), _as_scalar(ratio, "ratio")
    xp = _xp(a, b, q)
    levels = xp.stack([xp.ones_like(q), xp.sqrt(q), xp.zeros_like(q)])
    return Pulse(xp.stack([a, a + b]), levels, rise_time, "two_step")


def schedule(times, amplitudes, rise_time: float = 0.0) -> Pulse:
    """General piecewise-constant pulse.

    amplitudes[i] holds on [times[i], times[i+1]); times[0] must be 0 and the
    times strictly increasing.

    * len(times) == len(amplitudes) + 1: the field is 0 after times[-1]
      (times[-1] is the end of the pulse);
    * len(times) == len(amplitudes): the last amplitude holds forever.

    Example: ``schedule([0, 5, 10], [1, -1])`` is BP(5, 5);
    ``schedule([0, 3], [1, 0.5])`` is 1 until 3, then 0.5 forever.
    """
    t = check_float_array(times, "times").reshape(-1)
    amp = check_float_array(amplitudes, "amplitudes").reshape(-1)
    nt, na = t.shape[0], amp.shape[0]
    if na == 0:
        raise ValueError("schedule: amplitudes must not be empty")
    if nt not in (na, na + 1):
        raise ValueError(
            f"schedule: len(times) must be len(amplitudes) ({na}, last level holds forever) "
            f"or len(amplitudes) + 1 ({na + 1}, field off after the last time); got {nt}"
        )
    tn = concrete_np(t)
    if tn is not None:
        if not np.all(np.isfinite(tn)):
            raise ValueError(f"schedule: times must be finite, got {tn.tolist()}")
        if tn[0] != 0:
            raise ValueError(f"schedule: times[0] must be 0, got {float(tn[0])!r}")
        if np.any(np.diff(tn) <= 0):
            raise ValueError(f"schedule: times must be strictly increasing, got {tn.tolist()}")
    an = concrete_np(amp)
    if an is not None and not np.all(np.isfinite(an)):
        raise ValueError(f"schedule: amplitudes must be finite, got {an.tolist()}")
    if nt == na + 1:
        levels = jnp.concatenate([amp, jnp.zeros((1,), amp.dtype)])
    else:
        levels = amp
    return Pulse(t[1:], levels, rise_time, "schedule")


# ----------------------------------------------------------------------------
# smooth waveforms (jaxves.waveforms, which builds on Pulse: imported last)
# ----------------------------------------------------------------------------
from . import waveforms  # noqa: E402  (waveforms imports Pulse from this module)


def ac(frequency, width=None, phase=0.0, amplitude=1.0):
    """AC field e(t) = amplitude sin(2 pi frequency t + phase); frequency > 0 cyclic, in 1/t_c
    (``units.DimensionalSetup`` converts Hz); ``width``: a burst of that length (None: forever)."""
    envelope = dc() if width is None else unipolar(width)
    return envelope * waveforms.Sine(frequency, phase) * amplitude


def exponential(tau, amplitude=1.0):
    """Capacitor discharge e(t) = amplitude exp(-t / tau), tau > 0 (units of t_c)."""
    return dc() * waveforms.Decay(tau) * amplitude


def waveform(times, values):
    """A recorded trace e(t): C1 cubic Hermite through (times, values) (strictly increasing times),
    constant outside the record (``waveforms.Sampled``)."""
    return dc() * waveforms.Sampled(times, values)
