"""Input validation shared by the public entry points (runs before any compile)."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

X64_HINT = "jaxves needs float64: call jax.config.update('jax_enable_x64', True) before using jaxves"


def require_x64() -> None:
    """Raise if JAX runs in float32 (the default); entry points switch float64 on."""
    if not jax.config.jax_enable_x64:
        raise TypeError(X64_HINT)


def check_float_array(x, name: str):
    """Refuse float32/float16 arrays; return a float64 jnp array."""
    require_x64()
    dtype = getattr(x, "dtype", None)
    if dtype is not None and jnp.issubdtype(dtype, jnp.floating) and dtype != jnp.float64:
        raise TypeError(f"{name} has dtype {dtype}; {X64_HINT} and pass float64 arrays")
    return jnp.asarray(x, dtype=jnp.float64)


def is_concrete(x) -> bool:
    """True when x is a plain number/array (not a tracer), so its value can be checked."""
    return not isinstance(x, jax.core.Tracer)


def check_range(name: str, value, low=-math.inf, high=math.inf, low_open=False, high_open=False):
    """Raise ValueError naming the parameter unless low <(=) value <(=) high (skipped for tracers)."""
    if not is_concrete(value):
        return
    v = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {value}")
    bad_low = np.any(v <= low) if low_open else np.any(v < low)
    bad_high = np.any(v >= high) if high_open else np.any(v > high)
    if bad_low or bad_high:
        lo = "(" if low_open else "["
        hi = ")" if high_open else "]"
        raise ValueError(f"{name} = {value} is outside the valid range {lo}{low}, {high}{hi}")
