"""How jaxves's programs are compiled: XLA's options by kind of program.

A fresh process spends most of its time compiling (benchmarks/results/speed.md): XLA's CPU
back end optimises every program for speed, which pays off for the stepping program (run
thousands of times) but not for the programs that run once per run or shape (the
stress-free shape's JAX Newton solve and its sampling for a traced nu, the t = 0 electrostatics, a
resampling).

``QUICK`` options compile with XLA's CPU loop emitters instead of its fusion emitters and
LLVM at optimisation level 1: the programs that run once use them; the stepping program's XLA
compile takes ~0.55x the time with them, at ~1.5x the time per step (benchmarks/results/
optimise_choice.md; compile_profile.md, section 3: XLA's other options measured there save nothing or
cost as much per step). A program that runs fewer steps than the break-even (``BREAK_EVEN_STEPS``)
gets its result sooner with them; a program used again (sweeps, fits, reruns) pays off optimised.
``Numerics.compile`` chooses: 'quick', 'optimised', or 'auto' (default), which the entry points that
plan their steps resolve by the steps planned (``chosen``: ``jaxves.solve`` and ``jaxves.simulate``
by the run's steps, sweeps by all members' steps); error-controlled steps and the fits of
``jaxves.inference`` take 'optimised' for 'auto' (a program staged inside another, under jit, vmap or
grad, takes the enclosing program's options). The gradients of
``jaxves.design.value_and_grad`` take ``optimise=False`` for the quick compile.

Optimised programs on a CPU with AVX-512 are compiled for its 512-bit vectors (``WIDE``; XLA
prefers 256 bits by default): the ring kernels and the other elementwise work of a step run 8
doubles per instruction instead of 4: a time step at n = 16-32 takes 0.83-0.89x the CPU time
(0.93x at n = 48), the kernels 0.79x, at the same compile time and with results equal to
round-off (benchmarks/results/vector_width.md). ``$JAXVES_VECTOR_BITS = 256`` keeps XLA's default.

On other back ends than the CPU the options are XLA's defaults (not measured there).
"""
from __future__ import annotations

import dataclasses
import functools
import os
import threading

import equinox as eqx
import jax
import numpy as np

QUICK = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}
#: the options of an optimised program on a CPU with AVX-512
WIDE = {"xla_cpu_prefer_vector_width": 512}
#: environment variable that sets the vector bits (256: XLA's default preference, also on AVX-512)
VECTOR_BITS_ENV = "JAXVES_VECTOR_BITS"


@functools.lru_cache(maxsize=1)
def cpu_vector_bits(cpuinfo: str = "/proc/cpuinfo") -> int:
    """Bits of the widest vectors this CPU gives XLA: $JAXVES_VECTOR_BITS if set, else 512 where
    ``cpuinfo`` lists avx512f, else 256 (also where the file cannot be read: XLA's own preference)."""
    if VECTOR_BITS_ENV in os.environ:
        text = os.environ[VECTOR_BITS_ENV]
        if text not in ("256", "512"):
            raise ValueError(f"${VECTOR_BITS_ENV} = {text!r} must be 256 or 512")
        return int(text)
    try:
        with open(cpuinfo) as fh:
            flags = next((line.split(":", 1)[1].split() for line in fh if line.startswith("flags")), [])
    except OSError:
        return 256
    return 512 if "avx512f" in flags else 256


#: path -> {n: steps}: the run length above which the optimised stepping program gives a run's result
#: sooner than the quick one, (optimised - quick compile) / (quick - optimised step time), measured on two
#: cores for simulate's chunk of UP(t_m) on the mirror path ('mirror') and the general path ('none')
#: (benchmarks/results/optimise_choice.md)
BREAK_EVEN_STEPS = {"mirror": {16: 11347, 24: 5821, 32: 4241, 48: 2888, 64: 1476},
                    "none": {16: 6843, 24: 2413, 32: 2630, 48: 1028, 64: 717}}


def break_even_steps(n: int, symmetry: str = "none") -> float:
    """``BREAK_EVEN_STEPS`` of the path (symmetry 'mirror', else the general path) at n: interpolated
    linearly in (log n, log steps), extended with the slope of the end intervals beyond the measured n."""
    table = BREAK_EVEN_STEPS["mirror" if symmetry == "mirror" else "none"]
    ns, steps = (np.log(np.asarray(v, dtype=np.float64)) for v in zip(*sorted(table.items())))
    x = np.log(n)
    k = int(np.clip(np.searchsorted(ns, x) - 1, 0, ns.size - 2))
    slope = (steps[k + 1] - steps[k]) / (ns[k + 1] - ns[k])
    return float(np.exp(steps[k] + slope * (x - ns[k])))


def chosen(numerics, steps: int | None):
    """``numerics`` with ``compile = 'auto'`` resolved for a program that runs ``steps`` steps: 'quick'
    below ``break_even_steps(numerics.n, numerics.symmetry)``, else 'optimised' (also for steps None: not
    known before the run). Other settings are returned as they are."""
    if numerics.compile != "auto":
        return numerics
    quick = steps is not None and steps < break_even_steps(numerics.n, numerics.symmetry)
    return dataclasses.replace(numerics, compile="quick" if quick else "optimised")


def is_quick(numerics) -> bool:
    """True when ``numerics`` asks for the quick compile ('auto' unresolved: the optimised one)."""
    return numerics.compile == "quick"


def options(quick: bool) -> dict | None:
    """XLA compiler options: on the CPU ``QUICK`` for a quick compile, else ``WIDE`` where the CPU has
    512-bit vectors; otherwise None (XLA's defaults)."""
    if jax.default_backend() != "cpu":
        return None
    if quick:
        return QUICK
    return WIDE if cpu_vector_bits() >= 512 else None


def jit(fn=None, *, quick: bool = False, **jit_kwargs):
    """``equinox.filter_jit`` of ``fn``; with ``quick``, compiled with ``QUICK`` on the CPU.

    The back end is read at the first call (importing jaxves initialises no back end).
    """
    if fn is None:
        return functools.partial(jit, quick=quick, **jit_kwargs)
    return _by_backend(lambda compiler_options: eqx.filter_jit(fn, compiler_options=compiler_options, **jit_kwargs),
                       fn, quick)


def array_jit(fn, *, quick: bool = False):
    """``jax.jit`` of ``fn`` (every argument traced, so new values reuse the program); with ``quick``,
    compiled with ``QUICK`` on the CPU."""
    return _by_backend(lambda compiler_options: jax.jit(fn, compiler_options=compiler_options), fn, quick)


def _by_backend(make, fn, quick: bool):
    """``make(compiler_options)`` per back end, built at the first call there (``call.lower`` lowers it)."""
    compiled = {}

    def program(args, kwargs):
        # Inside an enclosing program (a new array is then a tracer) or a transformation (traced
        # arguments: grad and vmap stage the program too), XLA's defaults: JAX takes compiler options
        # on top-level programs only.
        # (device_put of a numpy constant: a tracer inside a trace, and no program compiled outside)
        probe = jax.device_put(np.float64(0.0))
        staged = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((probe, args, kwargs)))
        key = None if staged else jax.default_backend()
        if key not in compiled:
            compiled[key] = make(None if staged else options(quick))
        return compiled[key]

    @functools.wraps(fn)
    def call(*args, **kwargs):
        return program(args, kwargs)(*args, **kwargs)

    call.lower = lambda *args, **kwargs: program(args, kwargs).lower(*args, **kwargs)
    return call


def compile_ahead(program, *args, **kwargs) -> threading.Thread:
    """Lower ``program`` (made by this module) for these arguments now and compile it in a background
    thread.

    Tracing and lowering hold the GIL, so they run here, before the caller's next work; XLA compiles
    outside the GIL, so that work (the t = 0 electrostatics, say) then runs on another core meanwhile.
    A later call whose arguments have the same shapes, dtypes and static values finds the program
    compiled (JAX's in-memory cache). Join the thread before that call (else the call compiles the
    program a second time). A failure is left to the call to raise.
    """
    try:
        lowered = program.lower(*args, **kwargs)
    except Exception:  # noqa: BLE001 -- the call itself traces again and raises
        lowered = None

    def work():
        try:
            if lowered is not None:
                lowered.compile()
        except Exception:  # noqa: BLE001 -- the call itself compiles again and raises
            pass

    thread = threading.Thread(target=work, name=f"compile {getattr(program, '__name__', 'program')}", daemon=True)
    thread.start()
    return thread


def by_numerics(numerics_of):
    """Decorator: the program compiled with ``QUICK`` where ``is_quick(numerics_of(*args, **kwargs))``,
    else optimised: for the programs that run the steps (``Numerics.compile``)."""
    def wrap(fn):
        optimised, quick = jit(fn), jit(fn, quick=True)

        def program(args, kwargs):
            return quick if is_quick(numerics_of(*args, **kwargs)) else optimised

        @functools.wraps(fn)
        def call(*args, **kwargs):
            return program(args, kwargs)(*args, **kwargs)

        call.lower = lambda *args, **kwargs: program(args, kwargs).lower(*args, **kwargs)
        return call

    return wrap


#: a program whose first argument is a ``Stepper`` (``by_numerics`` of its numerics)
stepping = by_numerics(lambda stepper, *args, **kwargs: stepper.numerics)
