"""The step grid of a pulse: a static number of steps per segment, laid out smoothly in the switch times.

Time integration without events
-------------------------------
``segments(switch_times, t_end)`` clips the k + 1 segments to ``[0, t_end]``;
``segment_steps(switch_times, t_end, dt)`` (concrete values only) picks a static number of steps per
segment; ``step_grid(switch_times, t_end, n_steps)`` then returns start times, step sizes
``dt_i = len_i / n_i`` and the segment of each step (the pulse or waveform gives the levels).  Every returned quantity is a
smooth function of the switch times (away from clipping at 0 / t_end), so
``jax.grad`` with respect to pulse widths works through a fixed-step
``lax.scan`` with no event handling.  For ``jax.vmap`` over widths, compute
``n_steps`` once (e.g. from the longest pulse) and keep it fixed; segments
that shrink to zero length then give steps with ``dt = 0``.

Graded steps after a switch: ``ramp`` (static tuple of relative sizes < 1,
e.g. ``Numerics.ramp()``) makes every segment begin with steps of
``ramp[0] * dt, ramp[1] * dt, ...`` (scaled up slightly so that they fill a
whole number of equal steps) before its equal steps; the equal steps keep
their size len_i / ceil(len_i / dt) and their grid, so frames land on the
same times with and without the ramp.  A segment shorter than the ramp gets
graded steps only: the shortest prefix of the ramp that covers it, so that
the step sizes keep growing by the ramp's ratio and stay below dt.  This resolves the fast transients
after a switch (after a field reversal of a charged membrane the tension is
strongly negative for about one time unit) for a few extra steps, and stays
smooth in the switch times.

Every function takes the switch times (k,) of a pulse or drive (``jaxves.pulses``,
``jaxves.waveforms``); segment i spans [switch_{i-1}, switch_i] with switch_{-1} = 0
and switch_k = t_end.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import concrete_np, need_concrete

__all__ = ["segments", "segment_steps", "step_grid", "segment_starts", "check_ramp"]


def check_ramp(ramp) -> np.ndarray:
    """The ramp as a numpy array; entries must be in (0, 1]."""
    r = np.asarray(ramp, dtype=np.float64).reshape(-1)
    if r.size and not (np.all(np.isfinite(r)) and np.all(r > 0) and np.all(r <= 1)):
        raise ValueError(f"ramp: relative step sizes must be in (0, 1], got {r.tolist()}")
    return r


def _ramp_slots(ramp: np.ndarray) -> int:
    """Whole equal steps that a ramp fills: its sizes are scaled up (by < 1 + 1/slots)
    to sum to this integer, so the equal steps after it lie on the segment's
    uniform grid len_i / ceil(len_i / dt) (frames and switch times stay on it)."""
    return int(math.ceil(float(np.sum(ramp)) - 1e-9)) if ramp.size else 0


def _steps_of_segment(ramp: np.ndarray, units: float) -> int:
    """Steps of a segment ``units`` = length / dt long.

    Long enough for the ramp (ceil(units) > slots): the ramp, then the equal
    steps it does not fill. Shorter: graded steps only, the shortest prefix of
    the ramp that covers the segment (scaled down to fit it), so that the
    step sizes still grow by the ramp's ratio and stay below dt.
    """
    uniform = max(1, int(math.ceil(units - 1e-9)))
    slots = _ramp_slots(ramp)
    if uniform > slots:
        return uniform + ramp.size - slots
    covered = np.cumsum(ramp)
    return min(int(np.searchsorted(covered, units * (1.0 - 1e-12))) + 1, ramp.size)


def _segment_weights(ramp: np.ndarray, n: int) -> np.ndarray:
    """Relative sizes (summing to 1) of the n steps of a segment (inverse of ``_segment_steps``):
    n <= len(ramp): the first n ramp entries; otherwise the ramp scaled to fill its
    slots, then equal steps."""
    if not ramp.size:
        w = np.ones(n)
    elif n <= ramp.size:
        w = ramp[:n]
    else:
        w = np.concatenate([ramp * (_ramp_slots(ramp) / ramp.sum()), np.ones(n - ramp.size)])
    return w / w.sum()


def segments(switch_times, t_end):
    """(starts, ends), each of static length k + 1: the segments clipped to [0, t_end] (a segment
    past t_end has zero length). Differentiable in the switch times and t_end (smooth away from clipping)."""
    tn = concrete_np(t_end)
    if tn is not None and (not np.isfinite(tn) or tn < 0):
        raise ValueError(f"segments: t_end must be a finite number in [0, inf), got {float(tn)!r}")
    s = concrete_np(switch_times)
    if s is not None and tn is not None:  # concrete (host planning): numpy, nothing to compile
        return _bounds(np, s, tn)
    return _segments_impl(switch_times, jnp.asarray(t_end, dtype=jnp.float64))


def segment_steps(switch_times, t_end, dt, ramp: tuple = ()) -> tuple:
    """Static step counts per segment for a target step size dt.

    Without ramp: n_i = max(1, ceil(len_i / dt - 1e-9)) for segments of positive length, 0 for
    zero-length ones. With a ramp (relative sizes of the first steps, see the module docstring):
    the ramp plus the equal steps it does not fill, or for a segment shorter than the ramp the
    shortest covering prefix of the ramp. Needs concrete values (raises TypeError when traced)."""
    v = need_concrete("Pulse.steps", switch_times=switch_times, t_end=t_end, dt=dt)
    t_end, dt = float(v["t_end"]), float(v["dt"])
    if not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"steps: dt must be a finite number in (0, inf), got {dt!r}")
    if not math.isfinite(t_end) or t_end < 0:
        raise ValueError(f"steps: t_end must be a finite number in [0, inf), got {t_end!r}")
    ramp = check_ramp(ramp)
    inner = np.clip(v["switch_times"], 0.0, t_end)
    lengths = np.concatenate([inner, [t_end]]) - np.concatenate([[0.0], inner])
    return tuple(_steps_of_segment(ramp, length / dt) if length > 0 else 0 for length in lengths)


def step_grid(switch_times, t_end, n_steps, ramp: tuple = ()):
    """(t_start, dt, segment) per step, arrays of total length sum(n_steps).

    Segment i is split into its n_i steps in fixed proportions (equal steps, or the graded steps
    followed by equal steps), so t_start and dt are smooth functions of the switch times;
    segment (numpy, static) is the segment index of every step."""
    n_steps = tuple(int(n) for n in n_steps)
    k1 = int(jnp.shape(switch_times)[0]) + 1
    if len(n_steps) != k1:
        raise ValueError(f"step_times: n_steps must have one entry per segment ({k1}), got {len(n_steps)}")
    if any(n < 0 for n in n_steps) or sum(n_steps) == 0:
        raise ValueError(f"step_times: n_steps must be >= 0 with a positive sum, got {n_steps}")
    ramp = check_ramp(ramp)
    starts, ends = segments(switch_times, t_end)
    lengths = ends - starts
    ln = concrete_np(lengths)
    if ln is not None:
        bad = [i for i, (n, L) in enumerate(zip(n_steps, ln)) if n == 0 and L > 0]
        if bad:
            raise ValueError(
                f"step_times: segments {bad} have positive length {ln[bad].tolist()} but 0 steps; "
                "use Pulse.steps(t_end, dt) or give every such segment >= 1 step"
            )
    # static bookkeeping in numpy: step i of a segment starts at frac_i of its length and has a
    # share share_i of it; gathers in jnp
    seg, frac, share = [], [], []
    for i, n in enumerate(n_steps):
        if not n:
            continue
        w = _segment_weights(ramp, n)
        seg.append(np.full(n, i))
        frac.append(np.concatenate([[0.0], np.cumsum(w)[:-1]]))
        share.append(w)
    seg, frac, share = (np.concatenate(x) for x in (seg, frac, share))
    t0, dt = (_grid if isinstance(starts, np.ndarray) else _grid_impl)(starts, lengths, seg, frac, share)
    return t0, dt, seg


def segment_starts(n_steps) -> np.ndarray:
    """True on the first step of every non-empty segment of a plan with n_steps[i] steps in segment i."""
    flags = np.zeros(int(sum(n_steps)), dtype=bool)
    starts = np.cumsum((0,) + tuple(int(n) for n in n_steps))[:-1]
    flags[starts[np.asarray(n_steps) > 0]] = True
    return flags


def _grid(starts, lengths, seg, frac, share):
    """(t_start, dt) of every step from its segment's bounds (numpy or jax arrays alike)."""
    length = lengths[seg]
    return starts[seg] + length * frac, length * share


_grid_impl = jax.jit(_grid)


def _bounds(xp, s, t_end):
    """(starts, ends) of the segments clipped to [0, t_end], in numpy or jax.numpy (``xp``)."""
    inner = xp.clip(s, 0.0, t_end)
    return xp.concatenate([xp.zeros((1,), t_end.dtype), inner]), xp.concatenate([inner, t_end[None]])


_segments_impl = jax.jit(functools.partial(_bounds, jnp))
