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
    if not isinstance(x, (jax.Array, jax.core.Tracer)):  # numbers and lists through numpy: no program compiled
        x = np.asarray(x, dtype=np.float64)
    return jnp.asarray(x, dtype=jnp.float64)


def is_concrete(x) -> bool:
    """True when x is a plain number/array (not a tracer), so its value can be checked."""
    return not isinstance(x, jax.core.Tracer)


def format_interval(low, high, low_open=False, high_open=False) -> str:
    """The interval as text, e.g. '(0, 1]' or '[0, inf)' (an infinite end is open)."""
    lo = "(" if low_open or low == -math.inf else "["
    hi = ")" if high_open or high == math.inf else "]"
    return f"{lo}{low:g}, {high:g}{hi}"


def in_range(value, low=-math.inf, high=math.inf, low_open=False, high_open=False) -> bool:
    """True when every entry of ``value`` is finite and inside the interval."""
    v = np.asarray(value, dtype=float)
    return bool(np.all(np.isfinite(v)) and np.all(v > low if low_open else v >= low)
                and np.all(v < high if high_open else v <= high))


def check_range(name: str, value, low=-math.inf, high=math.inf, low_open=False, high_open=False):
    """Raise ValueError naming the parameter unless low <(=) value <(=) high (skipped for tracers)."""
    if not is_concrete(value):
        return
    if not np.all(np.isfinite(np.asarray(value, dtype=float))):
        raise ValueError(f"{name} must be finite, got {value}")
    if not in_range(value, low, high, low_open, high_open):
        raise ValueError(f"{name} = {value} is outside the valid range "
                         f"{format_interval(low, high, low_open, high_open)}")


def concrete_np(x):
    """numpy copy of x, or None if x is (or contains) a tracer."""
    if not is_concrete(x):
        return None
    try:
        return np.asarray(x, dtype=float)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def need_concrete(method: str, **values) -> dict:
    """{name: numpy value}; TypeError naming ``method`` and the first traced value."""
    out = {}
    for name, val in values.items():
        v = concrete_np(val)
        if v is None:
            raise TypeError(
                f"{method} needs concrete (non-traced) values but {name} is traced "
                "(inside jit/vmap/grad). Call it outside the transformed function and pass "
                "the result in as a static argument."
            )
        out[name] = v
    return out
